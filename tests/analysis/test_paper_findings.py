"""What the paper comparison says in words: the published order of GPPO and PPO against ours."""

from __future__ import annotations

import math

import pandas as pd

from gppo.analysis.paper import PAPER, findings, order

NAN = math.nan


def _row(env: str, algorithm: str, ours: tuple[float, float, float], tail=(NAN,) * 3) -> dict:
    cell = next(c for c in PAPER.cells if c.env == env and c.algorithm == algorithm)
    return {
        "env": env,
        "algorithm": algorithm,
        "paper_iqm": cell.iqm,
        "paper_iqm_low": cell.low,
        "paper_iqm_high": cell.high,
        "our_eval_iqm": ours[0],
        "our_eval_iqm_low": ours[1],
        "our_eval_iqm_high": ours[2],
        "our_tail_iqm": tail[0],
        "our_tail_iqm_low": tail[1],
        "our_tail_iqm_high": tail[2],
    }


def test_order_compares_intervals_not_points() -> None:
    assert order((10, 8, 12), (5, 4, 7)) == "ahead"
    assert order((5, 4, 7), (10, 8, 12)) == "behind"
    assert order((10, 6, 12), (5, 4, 7)) == "overlap"  # points apart, intervals not
    assert order((10, 7, 12), (5, 4, 7)) == "overlap"  # touching is sharing a value
    assert order((NAN, NAN, NAN), (5, 4, 7)) == "none"


def test_findings_say_whether_the_published_order_holds() -> None:
    data = pd.DataFrame(
        [
            # Walker2d-v5: the paper has GPPO ahead; ours reverses it at the final evaluation
            # and overlaps at the end of training.
            _row("Walker2d-v5", "ppo", (900, 850, 950), (700, 600, 800)),
            _row("Walker2d-v5", "gppo", (500, 400, 600), (750, 650, 850)),
            # Humanoid-v5: the paper has GPPO behind; ours agrees.
            _row("Humanoid-v5", "ppo", (300, 290, 310)),
            _row("Humanoid-v5", "gppo", (200, 190, 210)),
        ]
    )
    walker, humanoid = findings(data)
    assert walker.startswith("Walker2d-v5: the paper has GPPO ahead of PPO (final IQM 2525 [")
    assert "ours, final evaluation: GPPO behind PPO (500 [400, 600] vs 900 [850, 950]), " \
        "the paper's order is reversed" in walker  # fmt: skip
    assert "ours, end of training: the GPPO and PPO intervals overlap" in walker
    assert walker.endswith("the paper's order is not resolved.")
    assert humanoid.startswith("Humanoid-v5: the paper has GPPO behind PPO")
    assert "ours, final evaluation: GPPO behind PPO" in humanoid
    assert "the paper's order holds" in humanoid
    assert "ours, end of training: no runs of both" in humanoid


def test_an_environment_without_both_algorithms_says_nothing() -> None:
    data = pd.DataFrame([_row("Walker2d-v5", "ppo", (900, 850, 950))])
    assert findings(data) == []
