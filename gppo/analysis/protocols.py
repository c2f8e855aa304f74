"""GPPO against PPO protocol by protocol, beside the paper's published cells.

A study may run each algorithm under more than one protocol: the GPPO authors' (an entry with
``preset: authors``) and this project's defaults (an entry without a preset). A comparison is
like with like: GPPO under a protocol against PPO under the same one. For each pair and each
environment the paper reports, this module sets side by side

- the paper's statistic of training (:mod:`gppo.analysis.paper_statistic`): the IQM over runs
  of the training-episode returns at the last episode index every run of the pair reached,
  with the paper's 100-resample plain bootstrap, and the length of those episodes;
- the IQM of the final evaluation (each run's mean return; rliable's stratified bootstrap, the
  report's resamples) in every action mode the study evaluated in and at nominal gravity and
  the Moon's, since the paper does not say which its evaluation used; with the mean episode
  length and forward distance beside each return (a policy that stands still scores the
  alive bonus and moves nowhere);

and says, per measure, whether the published order of GPPO and PPO holds, is reversed or is not
resolved (their intervals overlap).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gppo.analysis import stats
from gppo.analysis.document import Section
from gppo.analysis.formatting import EMPTY, interval, number, plus_minus
from gppo.analysis.frames import StudyFrames
from gppo.analysis.paper import Reference, order, triple, verdict
from gppo.analysis.paper_statistic import at_episode, common_episode
from gppo.analysis.settings import Settings
from gppo.analysis.tables import Table
from gppo.analysis.wording import MODE_NAMES

#: The dynamics a final evaluation is compared at: the paper's training gravity and the
#: Moon's, its authors' evaluation default.
GRAVITIES = ("nominal", "gravity=moon")
#: The protocol of an entry without a preset.
OURS = "ours"


@dataclass(frozen=True)
class Pair:
    """GPPO and PPO under one protocol: the study's rows (entry labels) of each."""

    protocol: str
    gppo: str
    ppo: str


def protocol_pairs(entries: Mapping[str, tuple[str, str]]) -> list[Pair]:
    """One pair per protocol that has exactly one GPPO row and one PPO row.

    Args:
        entries: per study row (label), its algorithm and protocol (the entry's preset, or
            :data:`OURS`), in the study's order.
    """
    by_protocol: dict[str, dict[str, list[str]]] = {}
    for row, (algorithm, protocol) in entries.items():
        by_protocol.setdefault(protocol, {}).setdefault(algorithm, []).append(row)
    pairs = []
    for protocol, rows in by_protocol.items():
        gppo, ppo = rows.get("gppo", []), rows.get("ppo", [])
        if len(gppo) == 1 and len(ppo) == 1:
            pairs.append(Pair(protocol, gppo[0], ppo[0]))
    return pairs


def measures(frames: StudyFrames) -> list[tuple[str, str]]:
    """The final evaluations compared, as ``(mode, perturbation)``: every mode of the study
    at each of :data:`GRAVITIES` it evaluated on."""
    modes = frames.action_modes or ("mean",)
    return [(m, p) for m in modes for p in GRAVITIES if p in frames.eval_perturbations]


def _evaluation_rows(frames: StudyFrames, env: str, row: str) -> pd.DataFrame:
    modes = frames.modes if not frames.modes.empty else frames.final.assign(mode="mean")
    picked = (
        (modes["algorithm"] == row)
        & (modes["env"] == env)
        & (modes["train_perturbation"] == "nominal")
    )
    return modes[picked]


def _evaluation(
    rows: pd.DataFrame, mode: str, pert: str, settings: Settings, label: str
) -> dict[str, float]:
    """IQM [CI] over runs of the final evaluation in ``mode`` on ``pert``, with the mean over
    runs of the episode length and distance."""
    these = rows[(rows["mode"] == mode) & (rows["eval_perturbation"] == pert)].sort_values("seed")
    if these.empty:
        nan = float("nan")
        return {"iqm": nan, "low": nan, "high": nan, "length": nan, "distance": nan}
    scores = these["return_mean"].to_numpy(dtype=np.float64)[:, None]
    est = stats.interval_estimates(
        scores,
        lambda s: stats.pooled_iqm(s)[:, None],
        reps=settings.reps,
        seed=settings.seed,
        label=label,
        confidence=settings.confidence,
    )
    return {
        "iqm": float(est.point[0]),
        "low": float(est.low[0]),
        "high": float(est.high[0]),
        "length": float(these["length_mean"].mean()),
        "distance": float(these["distance_mean"].mean()),
    }


def protocol_data(frames: StudyFrames, reference: Reference, settings: Settings) -> pd.DataFrame:
    """One row per environment of ``reference`` that the study trains on, pair and algorithm of
    the pair, plus the published rows (protocol ``published``); see the module docstring for
    the measures."""
    pairs = protocol_pairs(frames_entries(frames))
    found = measures(frames)
    nan = float("nan")
    rows: list[dict[str, object]] = []
    for env in dict.fromkeys(c.env for c in reference.cells if c.env in frames.envs):
        for cell in (c for c in reference.cells if c.env == env):
            rows.append(
                {
                    "env": env,
                    "protocol": "published",
                    "algorithm": cell.algorithm,
                    "row": cell.algorithm,
                    "runs": cell.seeds,
                    "episode": cell.episodes,
                    "train_iqm": cell.iqm,
                    "train_low": cell.low,
                    "train_high": cell.high,
                    "train_length": nan,
                    "published_eval_mean": cell.eval_mean,
                    "published_eval_std": cell.eval_std,
                }
            )
        training = frames.training[
            (frames.training["env"] == env) & (frames.training["train_perturbation"] == "nominal")
        ]
        for pair in pairs:
            episode = common_episode(training, [pair.gppo, pair.ppo])
            for algorithm, row in (("gppo", pair.gppo), ("ppo", pair.ppo)):
                evaluation = _evaluation_rows(frames, env, row)
                est = (
                    at_episode(training, row, episode, seed=settings.seed, label=f"{env}/{row}")
                    if episode is not None
                    else None
                )
                out: dict[str, object] = {
                    "env": env,
                    "protocol": pair.protocol,
                    "algorithm": algorithm,
                    "row": row,
                    "runs": int(evaluation["seed"].nunique()),
                    "episode": episode if episode is not None else 0,
                    "train_iqm": est.point if est else nan,
                    "train_low": est.low if est else nan,
                    "train_high": est.high if est else nan,
                    "train_length": float(est.lengths.mean()) if est else nan,
                }
                for mode, pert in found:
                    label = f"protocols/{env}/{row}/{mode}/{pert}"
                    values = _evaluation(evaluation, mode, pert, settings, label)
                    out |= {f"{mode}@{pert}_{k}": v for k, v in values.items()}
                rows.append(out)
    return pd.DataFrame(rows)


def frames_entries(frames: StudyFrames) -> dict[str, tuple[str, str]]:
    """Per study row, its algorithm and protocol; rows the frames know nothing about are
    taken as their own algorithm under :data:`OURS`."""
    return {row: frames.entries.get(row, (row, OURS)) for row in frames.algorithms}


def _estimate(row: pd.Series, prefix: str) -> tuple[float, float, float]:
    """``(point, low, high)`` of the IQM of one measure (columns ``{prefix}iqm``, ``low``,
    ``high``) in a row of :func:`protocol_data`."""
    return triple(row, f"{prefix}iqm", prefix)


def protocol_findings(data: pd.DataFrame, frames: StudyFrames) -> list[str]:
    """Per environment and protocol, GPPO against PPO on each measure, and whether the
    paper's published order holds, is reversed or is not resolved there."""
    out = []
    for env in dict.fromkeys(data["env"]):
        here = data[data["env"] == env]
        published = here[here["protocol"] == "published"].set_index("algorithm")
        if not {"gppo", "ppo"} <= set(published.index):
            continue
        theirs = order(
            _estimate(published.loc["gppo"], "train_"), _estimate(published.loc["ppo"], "train_")
        )
        shown = {"ahead": "ahead of", "behind": "behind", "overlap": "level with"}[theirs]
        for protocol in dict.fromkeys(here["protocol"]):
            if protocol == "published":
                continue
            pair = here[here["protocol"] == protocol].set_index("algorithm")
            a, b = pair.loc["gppo"], pair.loc["ppo"]
            parts = []
            for name, prefix in (
                (f"training returns at episode {int(a['episode']):,}", "train_"),
                *(
                    (f"final evaluation, {MODE_NAMES.get(m, m)}, {p}", f"{m}@{p}_")
                    for m, p in measures(frames)
                ),
            ):
                ours = order(_estimate(a, prefix), _estimate(b, prefix))
                if ours == "none":
                    parts.append(f"{name}: no runs of both")
                    continue
                relation = {"ahead": "ahead", "behind": "behind", "overlap": "overlapping"}[ours]
                parts.append(
                    f"{name}: GPPO {relation} ({interval(*_estimate(a, prefix), 0, 0)} vs "
                    f"{interval(*_estimate(b, prefix), 0, 0)}), the published order "
                    f"{verdict(theirs, ours)}"
                )
            out.append(
                f"{env}, {protocol} protocol (the paper has GPPO {shown} PPO): "
                + "; ".join(parts)
                + "."
            )
    return out


def protocol_table(frames: StudyFrames, reference: Reference, settings: Settings) -> Table:
    """The published rows and each protocol's pair, per environment of ``reference``."""
    data = protocol_data(frames, reference, settings)
    display = []
    for record in data.to_dict("records"):
        published = record["protocol"] == "published"
        shown: dict[str, str] = {
            "env": str(record["env"]),
            "protocol": str(record["protocol"]),
            "row": str(record["row"]),
            "runs": str(record["runs"]),
            "training: episode": f"{int(record['episode']):,}" if record["episode"] else EMPTY,
            "training: IQM of returns": interval(
                record["train_iqm"], record["train_low"], record["train_high"], 0, 0
            ),
            "training: length": number(record["train_length"], 0),
        }
        for mode, pert in measures(frames):
            key = f"{mode}@{pert}_"
            column = f"final eval, {MODE_NAMES.get(mode, mode)}, {pert}"
            if published:
                shown[column] = EMPTY
                continue
            shown[column] = (
                interval(record[key + "iqm"], record[key + "low"], record[key + "high"], 0, 0)
                + f" (length {number(record[key + 'length'], 0)}, "
                f"distance {number(record[key + 'distance'], 1)})"
            )
        shown["published evaluation (100 ep.)"] = (
            plus_minus(record["published_eval_mean"], record["published_eval_std"])
            if published
            else EMPTY
        )
        display.append(shown)
    return Table(
        "protocols",
        "GPPO and PPO under each protocol, beside the published values",
        data,
        pd.DataFrame(display),
        (
            "Training: the IQM over runs of the returns in one training episode, the last "
            "index every run of the pair reached, with the paper's 100-resample plain "
            "bootstrap (the paper: episode 10,000).",
            f"Final evaluation: IQM over runs of each run's mean return, with {settings.reps:,}"
            "-resample stratified-bootstrap CIs; mean episode length and forward distance "
            "beside it.",
        ),
    )


def protocols_section(table: Table, frames: StudyFrames) -> Section:
    """The like-with-like comparison: what is compared, and what it says."""
    said = tuple(protocol_findings(table.data, frames))
    return Section(
        "Beside the paper, protocol by protocol",
        (
            "GPPO against PPO under the same protocol: the GPPO authors' (the rows run with "
            "`preset: authors`) and this project's defaults, each beside the published values. "
            "The paper's final IQM is its statistic of training, the returns of the training "
            "episodes at episode 10,000 over 3 seeds; ours is the same statistic at the last "
            "episode every run of the pair reached. Its evaluation rows give mean ± std over 100 "
            "episodes without saying at which gravity, so every final evaluation here is shown "
            "at nominal gravity and at the Moon's, in every action mode the study evaluated in.",
            *(("GPPO against PPO, by protocol and measure:",) if said else ()),
        ),
        (table,),
        items=said,
    )
