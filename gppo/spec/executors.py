"""Where a study's runs execute: worker processes on this machine, or tasks on a Ray cluster."""

from __future__ import annotations

import os
from typing import Annotated, Literal

from pydantic import Field, StrictStr

from gppo.spec.sections import Count, Section

#: Executor kinds, the discriminator values of :data:`ExecutorSpec`.
EXECUTOR_KINDS = ("local", "ray")


def _cpu_count() -> int:
    return os.cpu_count() or 1


class LocalExecutor(Section):
    """Each run in its own process on this machine, one torch thread each."""

    kind: Literal["local"] = "local"
    workers: Count = Field(default_factory=_cpu_count)
    """Runs at a time; default: the CPU count."""


class RayExecutor(Section):
    """Each run as a Ray task on an existing cluster (``ray start --head`` or a real one)."""

    kind: Literal["ray"]
    address: Annotated[StrictStr, Field(min_length=1)]
    """The cluster: ``auto``, ``ray://host:10001`` or ``host:6379``."""
    resources: dict[StrictStr, Annotated[float, Field(ge=0, allow_inf_nan=False)]] = Field(
        default_factory=dict
    )
    """Ray resources each run requests (``num_cpus``, ``num_gpus``, ``memory`` or custom
    names); empty: one CPU."""


ExecutorSpec = Annotated[LocalExecutor | RayExecutor, Field(discriminator="kind")]
