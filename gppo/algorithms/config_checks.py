"""Range checks every algorithm config runs at construction, so a value the engine cannot take
is refused when a study or ``--set`` is loaded, by name, before any worker starts.

Each raises ``ValueError`` (``AlgorithmEntry.make_config`` turns it into a one-line
``UsageError``) naming the algorithm, the field and the value.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


def positive(algorithm: str, config: Any, names: Iterable[str]) -> None:
    """Each of ``names`` is > 0, or ``None`` where the field allows it (``None`` means off)."""
    for name in names:
        value = getattr(config, name)
        if value is not None and not value > 0:
            raise ValueError(f"{algorithm}: {name} must be positive, got {value}")


def required_positive(algorithm: str, config: Any, names: Iterable[str]) -> None:
    """Each of ``names``, fields that are never ``None`` (sizes, counts, learning rates), is not
    ``<= 0``."""
    for name in names:
        if getattr(config, name) <= 0:
            raise ValueError(f"{algorithm}: {name} must be positive, got {getattr(config, name)}")


def non_negative(algorithm: str, config: Any, names: Iterable[str]) -> None:
    """Each of ``names`` is >= 0."""
    for name in names:
        value = getattr(config, name)
        if not value >= 0:
            raise ValueError(f"{algorithm}: {name} must be >= 0, got {value}")


def widths(algorithm: str, config: Any, names: Iterable[str]) -> None:
    """Each of ``names`` (hidden layer widths, or ``None`` for the default) is all > 0."""
    for name in names:
        value = getattr(config, name)
        if value is not None and any(w <= 0 for w in value):
            raise ValueError(f"{algorithm}: {name} widths must be positive, got {list(value)}")


def discounts(algorithm: str, config: Any) -> None:
    """``gamma`` in ``(0, 1]`` and ``gae_lambda`` in ``[0, 1]`` (PPO's and GPPO's GAE)."""
    if not 0 < config.gamma <= 1 or not 0 <= config.gae_lambda <= 1:
        raise ValueError(f"{algorithm}: gamma must be in (0, 1] and gae_lambda in [0, 1]")


def target_kl(algorithm: str, config: Any) -> None:
    """``target_kl`` is > 0, or ``None`` (no KL early stopping)."""
    if config.target_kl is not None and config.target_kl <= 0:
        raise ValueError(f"{algorithm}: target_kl must be positive or null, got {config.target_kl}")
