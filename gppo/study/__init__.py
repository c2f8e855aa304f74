"""Running a study: the runner, its cells, the executors and worker pools, the session around
the work, the estimate of its cost and the progress it shows."""
