"""Function approximators: MLP policies and critics (and, with GPPO, Deep Sigma-Point Processes)."""
