"""The phrases several parts of the report share: a count with its noun, how the CIs are
computed, and how each action mode is named."""

from __future__ import annotations

from gppo.analysis.frames import StudyFrames
from gppo.analysis.settings import Settings

#: How each action mode (``gppo.choices.ActionMode``) reads in a sentence.
MODE_PHRASES = {
    "mean": "deterministic actions",
    "sampled": "sampled actions",
    "authors": "actions sampled as the GPPO authors' code samples",
}
#: How each action mode is named in a column.
MODE_NAMES = {"mean": "mean action", "sampled": "sampled", "authors": "authors' sampler"}


def plural(count: int, word: str) -> str:
    """``1 task``, ``3 tasks``."""
    return f"{count} {word}{'' if count == 1 else 's'}"


def intervals(settings: Settings) -> str:
    """How the report's CIs are computed: coverage, method, resamples and seed."""
    return (
        f"{settings.confidence:.0%} percentile stratified-bootstrap CIs (rliable "
        f"`get_interval_estimates`, runs resampled within each task) from {settings.reps:,} "
        f"resamples, seeded from seed {settings.seed}"
    )


def headline_mode(frames: StudyFrames) -> str:
    """The study's headline action mode as a phrase (the first of ``evaluation.modes``, or
    what ``evaluation.deterministic`` says)."""
    evaluation = frames.provenance.get("evaluation", {})
    modes = evaluation.get("modes") or [
        "mean" if evaluation.get("deterministic", True) else "sampled"
    ]
    first = str(modes[0])
    return MODE_PHRASES.get(first, first)
