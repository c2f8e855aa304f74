"""How a number reads in a cell of a report table.

Every format is fixed-precision, so that the same estimates give byte-identical tables; a cell
without a value shows :data:`EMPTY`.
"""

from __future__ import annotations

import math

#: Shown in a cell that has no value.
EMPTY = "—"
#: Marks a cell computed from fewer finished runs than planned.
PARTIAL = "*"
#: The note under a table with such a cell.
PARTIAL_NOTE = f"{PARTIAL} fewer finished runs than planned (see the list of runs not used)."


def number(value: float, digits: int = 1) -> str:
    """``value`` with ``digits`` decimals, or :data:`EMPTY` for NaN."""
    return EMPTY if value is None or math.isnan(value) else f"{value:.{digits}f}"


def interval(
    point: float, low: float, high: float, digits: int = 1, ci_digits: int | None = None
) -> str:
    """``742.16 [686.7, 1081.7]``, the paper's form (``ci_digits`` default ``digits``)."""
    if math.isnan(point):
        return EMPTY
    ci = digits if ci_digits is None else ci_digits
    return f"{number(point, digits)} [{number(low, ci)}, {number(high, ci)}]"


def plus_minus(mean: float, std: float, digits: int = 1) -> str:
    """``654.8 ± 117.3``."""
    return EMPTY if math.isnan(mean) else f"{number(mean, digits)} ± {number(std, digits)}"


def runs_cell(runs: int, planned: int) -> str:
    """``3/3``, or ``2/3*`` when runs are missing."""
    return f"{runs}/{planned}" + (PARTIAL if runs < planned else "")


def steps(value: int) -> str:
    """``50000`` -> ``50k``, ``1250000`` -> ``1.25M``."""
    if value >= 1_000_000:
        return f"{value / 1e6:g}M"
    return f"{value / 1e3:g}k" if value >= 1000 else str(value)
