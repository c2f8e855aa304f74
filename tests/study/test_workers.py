"""The worker pool (gppo.study.workers): what a worker process starts with.

Workers are forked from a fork server that lives as long as the process that started it, so
two things must hold however many pools came before: a worker sees the parent's environment
as it is when its pool starts (not as it was when the server started), and it starts with
the modules that workers use already imported (the reason for the server).
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import Future
from typing import Any

import pytest

from gppo.study.workers import WORKER_MODULES, run_in_workers, start_server


def _environment_variable(name: str) -> str | None:
    return os.environ.get(name)


def _loaded(names: tuple[str, ...]) -> list[str]:
    """Which of ``names`` the worker had imported when it was handed this call."""
    return [name for name in names if name in sys.modules]


def _results(calls: list, workers: int = 2) -> list:  # type: ignore[type-arg]
    out: dict[int, object] = {}

    def done(index: int, future: Future[object]) -> None:
        out[index] = future.result()

    run_in_workers(calls, workers, lambda event: None, done)
    return [out[i] for i in range(len(calls))]


def test_a_worker_sees_the_environment_of_the_parent_when_its_pool_starts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    name = "GPPO_TEST_WORKER_ENVIRONMENT"
    monkeypatch.delenv(name, raising=False)
    start_server()
    assert _results([(_environment_variable, (name,))]) == [None]  # the server is running now
    monkeypatch.setenv(name, "after the server started")
    calls = [(_environment_variable, (name,))] * 2
    assert _results(calls) == ["after the server started"] * 2
    monkeypatch.delenv(name)
    assert _results(calls) == [None, None]


def test_a_worker_starts_with_the_worker_modules_imported() -> None:
    # torch's compiler stack and MLflow's SQL store are imported lazily by what workers run,
    # never by this test module: only the server's preload brings them in.
    lazy = ("torch._dynamo", "mlflow.store.tracking.sqlalchemy_store")
    assert set(lazy) <= set(WORKER_MODULES)
    assert _results([(_loaded, (WORKER_MODULES,))], workers=1) == [list(WORKER_MODULES)]


@pytest.mark.parametrize(
    ("options", "nodes", "said"),
    [
        pytest.param(
            {"num_cpus": 1.0}, [{"Alive": True, "Resources": {"CPU": 2.0}}], "", id="fits"
        ),
        pytest.param(
            {"num_cpus": 4.0},
            [
                {"Alive": True, "Resources": {"CPU": 2.0}},
                {"Alive": False, "Resources": {"CPU": 8.0}},
            ],
            "it asks for CPU 4; the most any node offers is 2",
            id="a dead node does not count",
        ),
        pytest.param(
            {"num_cpus": 1.0, "num_gpus": 1.0},
            [
                {"Alive": True, "Resources": {"CPU": 2.0}},
                {"Alive": True, "Resources": {"GPU": 1.0}},
            ],
            "it asks for CPU 1, GPU 1, which no single node offers together",
            id="not together",
        ),
        pytest.param(
            {"num_cpus": 1.0, "resources": {"tpu": 2.0}},
            [{"Alive": True, "Resources": {"CPU": 2.0, "tpu": 1.0}}],
            "it asks for tpu 2; the most any node offers is 1",
            id="custom",
        ),
        pytest.param({"num_cpus": 1.0}, [], "it has no node that is alive", id="no node"),
    ],
)
def test_what_no_node_can_place_is_said_by_name(
    options: dict[str, Any], nodes: list[dict[str, Any]], said: str
) -> None:
    from gppo.study.executors import unplaceable

    assert unplaceable(options, nodes) == said
