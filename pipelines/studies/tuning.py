"""The figure of a tuning (``hydra/sweeper=tune``, forage.tune): the best value against the trial.

``python -m pipelines.tuning <out>/tune/<name>`` reads the tuning's ``trials.parquet`` (columns in
forage/tune/outputs.py) and writes ``best_value.png`` beside it: each complete trial's score on
the tuning seeds (the mean over cells of the mean over seeds) against its number, the best so
far in the objective's direction (a step line), the failed trials (crosses on the axis), the
extra candidates (dashed lines) and the held-out scores of the re-scored trials (open circles
above their trial; the chosen one filled). Drawn here, on the analysis side, so that the
simulator's side imports no plotting.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

from ..base import plotting

TRIALS, FIGURE = "trials.parquet", "best_value.png"


def scores(trials: pd.DataFrame) -> pd.DataFrame:
    """One row per candidate and role: trial, state, role, score, chosen."""
    return (trials.groupby(["role", "trial"], sort=True)
            .agg(state=("state", "first"), score=("score", "first"), chosen=("chosen", "first")).reset_index())


def best_so_far(tuning: pd.DataFrame, direction: str) -> pd.Series:
    """The best score of the complete trials up to each trial (NaN before the first)."""
    s = tuning.set_index("trial")["score"].where(tuning.set_index("trial")["state"] == "complete")
    return s.cummax() if direction == "maximize" else s.cummin()


def draw(folder: Path, out: Optional[Path] = None) -> Path:
    trials = pd.read_parquet(Path(folder) / TRIALS)
    direction = str(trials["direction"].iat[0])
    per = scores(trials)
    tuning = per[(per.role == "tuning") & (per.trial >= 0)].sort_values("trial")
    fig, ax = plotting.figure()
    done = tuning[tuning.state == "complete"]
    ax.scatter(done.trial, done.score, s=14, color="tab:blue", label="trial (tuning seeds)")
    best = best_so_far(tuning, direction)
    ax.step(best.index, best.to_numpy(), where="post", color="tab:blue", lw=1.5, label="best so far")
    failed = tuning[tuning.state == "failed"]
    if len(failed):
        low = np.nanmin(per["score"]) if per["score"].notna().any() else 0.0
        ax.scatter(failed.trial, np.full(len(failed), low), marker="x", color="tab:red", label="failed trial")
    for _, e in per[(per.role == "tuning") & (per.trial < 0)].iterrows():
        ax.axhline(e.score, ls="--", lw=1, color="tab:gray", label=f"extra candidate {e.trial}")
    held = per[per.role == "held_out"]
    if len(held):
        ax.scatter(held.trial, held.score, s=40, facecolors="none", edgecolors="tab:orange", label="held-out seeds")
        chosen = held[held.chosen]
        ax.scatter(chosen.trial, chosen.score, s=40, color="tab:orange", label="chosen (held-out)")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"score ({direction})")
    ax.set_title(Path(folder).name, fontsize=9)
    ax.legend(fontsize=7, loc="best")
    return plotting.save(fig, out or Path(folder) / FIGURE)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.tuning", description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="a tuning's folder, <out>/tune/<name>")
    ap.add_argument("--out", type=Path, default=None, help=f"the figure (default: <folder>/{FIGURE})")
    a = ap.parse_args(argv)
    if not (a.folder / TRIALS).exists():
        print(f"pipelines.tuning: no {TRIALS} in {a.folder} (run the tuning: python -m forage ... -m hydra/sweeper=tune)")
        return 2
    print(draw(a.folder, a.out))
    return 0
