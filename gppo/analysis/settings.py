"""What a report's estimates depend on besides the data."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Settings:
    """What the estimates depend on besides the data.

    Attributes:
        reps: bootstrap resamples of every table estimate.
        curve_reps: resamples of the learning and uncertainty curves' bands (at most ``reps``):
            a band costs one estimate per point, so it gets fewer.
        seed: the seed every estimate's resamples derive from.
        confidence: the CIs' coverage.
        tail_fraction: the end of training whose episodes' mean return is a run's
            end-of-training score (the paper's final IQM is over training returns): episodes
            that ended in the last ``tail_fraction`` of the budget, in the budget's unit.
        curve_points: points along each learning curve.
    """

    reps: int = 50_000
    curve_reps: int = 2_000
    seed: int = 0
    confidence: float = 0.95
    tail_fraction: float = 0.1
    curve_points: int = 50
