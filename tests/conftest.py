"""Shared tiny configurations for the engine tests.

Every training run in the suite uses these overrides so that one run takes about a second on a
2-core CPU. No warning filters are added here: the suite runs with warnings as errors
(pyproject.toml) and nothing third-party has needed an exception so far.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import pytest
from study_helpers import TINY_OVERRIDES

from gppo.algorithms import Budget, Progress, TrainResult, train
from gppo.envs import EnvSpec

#: Parallel envs per algorithm in the tiny runs (PPO exercises the vector path, DDPG one env).
_TINY_NUM_ENVS: dict[str, int] = {"ppo": 2, "ddpg": 1, "gppo": 2}

#: A step budget that is a multiple of every num_envs above and not of PPO's rollout size
#: (128 transitions), so PPO's shorter last rollout is exercised; it covers 200-step episodes.
_TINY_STEPS = 600

#: Seconds after which one test fails rather than hanging the suite (an evaluation or training
#: loop that never meets its stopping condition would otherwise block CI forever). A guard
#: against hangs, not a speed check: generous, because the same test takes 2-3 times longer on
#: a 2-core machine without AMX than on one with it, and longer again when the machine is busy
#: (a 60 s limit failed end-to-end tests that took 60-65 s on such a machine).
_TEST_TIMEOUT_S = 300

#: ``(algorithm, seed, budget) -> (config, result, progress reports)``.
TinyTrain = Callable[[str, int, Budget], tuple[Any, TrainResult, list[Progress]]]


#: What to install when pytest-timeout is missing.
_TIMEOUT_MISSING = (
    "pytest-timeout is not installed in this Python environment ({python}), so the suite's "
    "per-test time limits (tests/conftest.py, @pytest.mark.timeout) would silently not apply "
    "and a hanging test would block forever: run the suite with nox -s tests (README), which "
    "installs the test dependency group, or pip install -c constraints.txt pytest-timeout"
)


def pytest_configure(config: pytest.Config) -> None:
    """Refuse to run without pytest-timeout rather than drop every test's time limit."""
    if not config.pluginmanager.hasplugin("timeout"):
        import sys

        raise pytest.UsageError(_TIMEOUT_MISSING.format(python=sys.executable))


#: The fixtures that start a Ray cluster (tests/study/test_study_services.py's head, and
#: tests/study/test_ray_node_failure.py's head and nodes): the tests that use them never run at the
#: same time as each other when the suite runs on several pytest-xdist workers (Ray's ports
#: and its shared temp folder).
_CLUSTER_FIXTURES = ("ray_head", "cluster")

#: Fixture scopes wider than one test, whose value a module's tests share.
_SHARED_SCOPES = ("class", "module", "package")


def _uses_a_shared_fixture(item: pytest.Item) -> bool:
    """Whether the test needs a fixture built once for several tests (a real study, a server).

    Reads pytest's fixture closure of the test, an attribute pytest has kept stable for years
    but does not document; where it is missing, the answer is yes (the safe side: the module's
    tests are kept together)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return True
    return any(
        definition.scope in _SHARED_SCOPES
        for definitions in info.name2fixturedefs.values()
        for definition in definitions
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Give every test a timeout (pytest-timeout, from the ``test`` dependency group), and put
    the tests in the order and groups that ``pytest -n N --dist loadgroup`` (nox's ``tests``
    session) spreads best over its workers.

    - The tests that use a Ray cluster share one ``xdist_group``, which keeps them on one
      worker, one after the other. Any other test that uses a fixture shared by its module's
      tests gets the group of its module, which keeps those tests on one worker and the
      fixture built once. Every other test goes wherever a worker is free.
    - Tests marked ``slow`` (the end-to-end runs, tens of seconds each) come first, so that
      the suite does not end with one worker still on a long test while the others are idle.
    """
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(_TEST_TIMEOUT_S))
        if item.get_closest_marker("xdist_group") is None:
            module = item.module.__name__.rpartition(".")[2] if item.module else item.nodeid
            if set(_CLUSTER_FIXTURES) & set(getattr(item, "fixturenames", ())):
                item.add_marker(pytest.mark.xdist_group("cluster"))
            elif _uses_a_shared_fixture(item):
                item.add_marker(pytest.mark.xdist_group(module))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: slow first


@pytest.fixture(scope="session")
def tiny_overrides() -> Callable[[str], dict[str, Any]]:
    """``tiny_overrides(name)``: a fresh copy of the tiny overrides of one algorithm."""

    def get(name: str) -> dict[str, Any]:
        if name not in TINY_OVERRIDES:
            pytest.fail(
                f"no tiny overrides for the algorithm {name!r}: add them to tests/conftest.py"
            )
        return copy.deepcopy(TINY_OVERRIDES[name])

    return get


@pytest.fixture(scope="session")
def tiny_steps() -> int:
    """The step budget of the tiny conformance runs."""
    return _TINY_STEPS


@pytest.fixture(scope="session")
def tiny_env() -> Callable[[str], EnvSpec]:
    """``tiny_env(name)``: the Pendulum-v1 spec an algorithm's tiny runs use."""

    def get(name: str) -> EnvSpec:
        return EnvSpec("Pendulum-v1", num_envs=_TINY_NUM_ENVS.get(name, 2))

    return get


@pytest.fixture(scope="session")
def tiny_train(
    tiny_overrides: Callable[[str], dict[str, Any]], tiny_env: Callable[[str], EnvSpec]
) -> TinyTrain:
    """``tiny_train(name, seed, budget)``: a tiny run on Pendulum-v1 that records its reports."""

    def run(name: str, seed: int, budget: Budget) -> tuple[Any, TrainResult, list[Progress]]:
        reports: list[Progress] = []

        def record(progress: Progress) -> None:
            reports.append(progress)

        config, result = train(
            name, tiny_env(name), seed, budget, tiny_overrides(name), callback=record
        )
        return config, result, reports

    return run
