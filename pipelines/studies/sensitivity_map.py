"""Where does the paper's result hold? A sensitivity map of task allocation (beyond the paper).

    python -m forage +experiment=sensitivity -m store.root=outputs/store     # the sweep
    python -m pipelines.sensitivity --store outputs/store [--experiment sensitivity] [--out outputs/figures]

A *cell* is one model configuration: the runs of the experiment that differ only in the seed.
The axes are the configuration keys that vary between cells (found from ``runs.config``, e.g.
``algorithm.leave.delta``, ``swarm.objects``, ``robot.speed``) plus the experiment duration.
When every run has the same duration, the duration axis is read inside the runs: P1 at time t
of a run is the final P1 of the same run stopped at t (a trial's state never depends on its
future), so ``--durations`` (default: the samples nearest to a quarter, a half and all of the run) are evaluated from
the ``trajectories`` samples; when the duration itself varies between cells, each run's final
P1 is used.

Per cell and duration, with the paper's rules (Sec. V-A):

- ``dip_pvalue``: Hartigan's dip test of the final P1 pooled over the cell's runs, as the
  median p-value over seeded jitters U(-delta/2, +delta/2) (delta of the cell's P1 rule: the
  values sit on a lattice of that step), as in ``stats.bimodality``; ``bimodal`` when below
  ``--alpha``. ``dip_pvalue_raw`` and Sarle's ``bimodality_coefficient`` are kept beside it.
- ``forager_fraction``: mean over runs of the fraction of robots whose P1 is above the midpoint
  of that run's minimum and maximum P1.
- ``p1_range``: mean over runs of max - min P1, relative to p_max - p_min (0: no spread at all).
- ``allocation``: ``bimodal`` and ``p1_range >= --min-range`` (default 0.5). The guard is needed:
  early in a run, or with a small delta, P1 has moved only a few lattice steps, and the values
  it takes are sparse (p_initial, minus delta after one failure, minus 3 delta after two, ...):
  the dip test then rejects unimodality for clusters a few deltas apart, which is not a split
  of the swarm into foragers and loafers. Such narrow cells are hatched on the map.

Outputs in ``--out``: ``sensitivity_dip_<experiment>.png`` and
``sensitivity_foragers_<experiment>.png`` (heatmaps: x and y the first two axes, one panel per
value of the other axes and per duration; the paper's parameters framed in red), and
``sensitivity_<experiment>.json`` / ``.csv`` with every cell's numbers.
"""
from __future__ import annotations

import argparse
import itertools
import json
import logging
from pathlib import Path
from typing import Optional, Sequence

import matplotlib.patches as mpatches
import numpy as np
import pandas as pd

from forage import store

from ..analyses import classify
from ..base import cli, files, plotting, text
from ..base.files import jsonable
from ..base.load import MissingData, complete_run_ids
from ..base.nested import flatten
from ..stats import bimodality, rule_replay
from ..stats.pvalues import ALPHA

log = logging.getLogger(__name__)
MIN_RANGE = bimodality.MIN_SPAN
N_JITTER = 25
DURATION = "timing.duration"
# Axes in the order they are laid out: x, y, then panel rows; keys not listed come after.
AXIS_ORDER = ("algorithm.leave.delta", "swarm.objects", "robot.speed", "timing.search_time", "swarm.robots")
# The paper's parameters (Set I: Tables I, III, IV; Set II: Tables V, VII, VIII) and forage's
# robot speed (docs/model.md; the paper gives none), keyed by algorithm name.
PAPER = {
    "original": {"algorithm.leave.delta": 0.0003, "swarm.objects": (30, 35), "timing.duration": 180.0,
                 "timing.search_time": 15.0, "robot.speed": 0.1, "swarm.robots": 15},
    "modified": {"algorithm.leave.delta": 0.0015, "swarm.objects": (30, 35), "timing.duration": 300.0,
                 "timing.search_time": 25.0, "robot.speed": 0.1, "swarm.robots": 15},
}
LABELS = {"algorithm.leave.delta": "VDR delta (P1)", "swarm.objects": "objects (type 1 + type 2)",
          "robot.speed": "robot speed (m/s)", "timing.search_time": "search time (s)",
          "timing.duration": "duration (s)", "swarm.robots": "robots"}


def load(root, experiment: str) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """The complete runs of ``experiment`` with their flattened configs, and their robots.

    Returns:
        (runs, robots, p1_samples): runs has run_id, seed and one column per config key;
        robots has run_id, robot, p1_final; p1_samples has run_id, robot, step, t, p1.

    Raises:
        MissingData: no runs of the experiment, or an incomplete or corrupt run.
    """
    runs = store.read(root, "runs", filters=[("experiment", "==", experiment)], columns=["run_id", "seed", "config"])
    if runs.empty:
        raise MissingData(f"store {root} has no runs of experiment '{experiment}'; make them with: "
                          f"python -m forage +experiment={experiment} -m store.root={root}")
    complete_run_ids(root, experiment, run_ids=list(runs["run_id"]))
    configs = pd.DataFrame([flatten(json.loads(c)) for c in runs["config"]]).drop(columns=["seed", "experiment"])
    runs = pd.concat([runs[["run_id", "seed"]].reset_index(drop=True), configs], axis=1)
    only = [("experiment", "==", experiment)]
    robots = store.read(root, "robots", filters=only, columns=["run_id", "robot", "p1_final"])
    samples = store.read(root, "trajectories", filters=only, columns=["run_id", "robot", "step", "t", "p1"])
    return runs, robots, samples


def axes_of(runs: pd.DataFrame) -> list[str]:
    """Config keys that vary between runs (seed excluded), in layout order."""
    keys = [c for c in runs.columns if c not in ("run_id", "seed") and runs[c].nunique(dropna=False) > 1]
    return sorted(keys, key=lambda k: (AXIS_ORDER.index(k) if k in AXIS_ORDER else len(AXIS_ORDER), k))


def p1_at(runs: pd.DataFrame, robots: pd.DataFrame, samples: pd.DataFrame, durations: Optional[Sequence[float]]) -> pd.DataFrame:
    """P1 of every robot at every duration: columns run_id, robot, duration, p1.

    Args:
        durations: times to read P1 at, each a multiple of the runs' record.every and at most
            their duration; None: the runs' own final P1 if durations vary between runs, else the
            samples nearest to a quarter, a half and all of the duration.

    Raises:
        MissingData: a requested duration was not sampled.
    """
    final = robots.merge(runs[["run_id", DURATION]], on="run_id").rename(columns={"p1_final": "p1", DURATION: "duration"})
    final = final[["run_id", "robot", "duration", "p1"]]
    if runs[DURATION].nunique() > 1:
        if durations is not None:
            raise MissingData("timing.duration varies between runs (it is a sweep axis): --durations does not apply")
        return final
    total = float(runs[DURATION].iloc[0])
    if durations is None:
        # The samples nearest to a quarter, a half and all of the run.
        every = float(runs["record.every"].iloc[0])
        durations = [float(np.round(total * f / every) * every) for f in (0.25, 0.5, 1.0)]
    durations = [float(d) for d in durations]
    parts = []
    for d in durations:
        if d == total:
            parts.append(final)
            continue
        at = samples[np.isclose(samples["t"], d)]
        if d > total or at["run_id"].nunique() != len(runs):
            raise MissingData(f"P1 at t = {d:g} s is not sampled in every run (duration {total:g} s, samples every "
                              f"{runs['record.every'].iloc[0]:g} s)")
        parts.append(at.assign(duration=d)[["run_id", "robot", "duration", "p1"]])
    return pd.concat(parts, ignore_index=True)


def summarise(runs: pd.DataFrame, p1: pd.DataFrame, rng: np.random.Generator, alpha: float = ALPHA,
              min_range: float = MIN_RANGE) -> tuple[pd.DataFrame, dict]:
    """One row per (cell, duration) with the statistics of the module docstring.

    Cells are visited in sorted order of their axis values, so a fixed ``rng`` seed gives the
    same jitters every time.
    """
    axes = axes_of(runs)
    df = p1.merge(runs, on="run_id")
    config_cols = [c for c in runs.columns if c not in ("run_id", "seed") and c not in axes]
    rows = []
    for key, cell in df.groupby(axes + ["duration"], sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        first = cell.iloc[0]
        lo, hi, delta = first["algorithm.leave.p_min"], first["algorithm.leave.p_max"], first["algorithm.leave.delta"]
        x = cell["p1"].to_numpy(float)
        at_min, at_max = rule_replay.at_bounds(x, lo, hi)
        p_med, _ = bimodality.jittered_dip_pvalue(x, delta, rng, N_JITTER)
        frac = classify.foragers(cell, "p1", "run_id").groupby(cell["run_id"]).mean()
        rows.append(dict(zip(axes + ["duration"], key), n_runs=int(cell["run_id"].nunique()), n_robots=len(x),
                         dip_pvalue=p_med, dip_pvalue_raw=bimodality.dip_test(x)[1], bimodal=bool(p_med < alpha),
                         bimodality_coefficient=bimodality.bimodality_coefficient(x),
                         forager_fraction=float(frac.mean()),
                         p1_range=bimodality.relative_span(x, cell["run_id"].to_numpy(), lo, hi),
                         at_p_max=float(np.mean(at_max)), at_p_min=float(np.mean(at_min))))
    table = pd.DataFrame(rows)
    table["allocation"] = table["bimodal"] & bimodality.wide_enough(table["p1_range"], min_range)
    algorithm = str(runs["algorithm.name"].iloc[0])
    fixed = {c: jsonable(runs[c].iloc[0]) for c in config_cols}
    meta = {"axes": axes + ["duration"], "alpha": alpha, "min_range": min_range, "n_jitter": N_JITTER, "algorithm": algorithm,
            "paper": jsonable(PAPER.get(algorithm, {})), "fixed": fixed,
            "n_cells": int(len(table)), "n_bimodal": int(table["bimodal"].sum()),
            "n_allocation": int(table["allocation"].sum())}
    return table, meta


def _label(key: str, v) -> str:
    if isinstance(v, tuple):
        return "+".join(str(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


def _is_paper(key: str, v, paper: dict) -> bool:
    if key == "duration":
        key = DURATION
    if key not in paper:
        return True
    ref = paper[key]
    return tuple(v) == tuple(ref) if isinstance(ref, tuple) else np.isclose(float(v), float(ref))


def plot(table: pd.DataFrame, meta: dict, value: str, title: str):
    """Heatmaps of ``value``: x, y the first two axes; a panel per other-axes value and duration."""
    axes = meta["axes"][:-1]
    if len(axes) < 2:
        raise MissingData(f"a map needs two swept axes besides the duration; this experiment varies {axes or 'nothing'}")
    xk, yk, rest = axes[0], axes[1], axes[2:]
    paper = {k: (tuple(v) if isinstance(v, list) else v) for k, v in meta["paper"].items()}
    xs = sorted(table[xk].unique())
    ys = sorted(table[yk].unique())
    row_keys = list(itertools.product(*[sorted(table[k].unique()) for k in rest])) or [()]
    durations = sorted(table["duration"].unique())
    fig, grid = plotting.figure(len(row_keys), len(durations), size=(3.3 * len(durations) + 1.2, 3.0 * len(row_keys) + 0.8),
                                squeeze=False, layout="constrained")
    log_scale = value == "dip_pvalue"
    for (i, rk), (j, d) in itertools.product(enumerate(row_keys), enumerate(durations)):
        ax = grid[i][j]
        ax.grid(False)
        sel = table[(table["duration"] == d)]
        for k, v in zip(rest, rk):
            sel = sel[sel[k] == v]
        z = np.full((len(ys), len(xs)), np.nan)
        narrow = np.zeros((len(ys), len(xs)), bool)
        for _, r in sel.iterrows():
            z[ys.index(r[yk]), xs.index(r[xk])] = r[value]
            narrow[ys.index(r[yk]), xs.index(r[xk])] = r["p1_range"] < meta["min_range"]
        shown = np.log10(np.maximum(z, 1e-4)) if log_scale else z
        im = ax.imshow(shown, origin="lower", cmap="viridis_r" if log_scale else "magma",
                       vmin=-4 if log_scale else 0, vmax=0 if log_scale else 1, aspect="auto")
        for (yi, y), (xi, x) in itertools.product(enumerate(ys), enumerate(xs)):
            if np.isnan(z[yi, xi]):
                continue
            small = log_scale and z[yi, xi] < 1e-4
            label = ("<1e-4" if small else text.number(z[yi, xi], 2)) + ("*" if log_scale and z[yi, xi] < meta["alpha"] else "")
            ax.text(xi, yi, label, ha="center", va="center", fontsize=8,
                    color="white" if (shown[yi, xi] > -2 if log_scale else shown[yi, xi] < 0.5) else "black")
            if log_scale and narrow[yi, xi]:
                ax.add_patch(mpatches.Rectangle((xi - 0.5, yi - 0.5), 1, 1, fill=False, hatch="///", ec="0.55", lw=0))
        panel_is_paper = all(_is_paper(k, v, paper) for k, v in zip(rest, rk)) and _is_paper("duration", d, paper)
        if panel_is_paper:
            for (yi, y), (xi, x) in itertools.product(enumerate(ys), enumerate(xs)):
                if _is_paper(xk, x, paper) and _is_paper(yk, y, paper):
                    ax.add_patch(mpatches.Rectangle((xi - 0.5, yi - 0.5), 1, 1, fill=False, ec="red", lw=2.5))
        ax.set_xticks(range(len(xs)), [_label(xk, x) for x in xs], fontsize=8)
        ax.set_yticks(range(len(ys)), [_label(yk, y) for y in ys], fontsize=8)
        head = [f"t = {d:g} s"] + [f"{LABELS.get(k, k).split(' (')[0]} {_label(k, v)}" for k, v in zip(rest, rk)]
        ax.set_title(", ".join(head), fontsize=9)
        if i == len(row_keys) - 1:
            ax.set_xlabel(LABELS.get(xk, xk), fontsize=9)
        if j == 0:
            ax.set_ylabel(LABELS.get(yk, yk), fontsize=9)
    cbar = fig.colorbar(im, ax=grid, shrink=0.6)
    cbar.set_label("log10 dip p-value (median over jitters)" if log_scale else value.replace("_", " "))
    fig.suptitle(title, fontsize=11)
    return fig


def write(table: pd.DataFrame, meta: dict, out, experiment: str) -> tuple[Path, Path]:
    """The numbers beside the figures: sensitivity_<experiment>.json (meta + cells) and .csv."""
    out = Path(out)
    cells = [jsonable(r) for r in table.to_dict("records")]
    js = files.write_json(out / f"sensitivity_{experiment}.json", dict(meta, experiment=experiment, cells=cells), sort_keys=True)
    csv = files.write_csv(table.assign(**{k: table[k].map(lambda v: _label(k, v)) for k in meta["axes"]
                                          if table[k].map(type).eq(tuple).any()}), out / f"sensitivity_{experiment}.csv")
    return js, csv


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.sensitivity", description="Heatmaps of task allocation over a parameter sweep.")
    cli.add_store(ap, required=True)
    ap.add_argument("--experiment", default="sensitivity")
    ap.add_argument("--out", type=Path, default=Path("outputs/figures"))
    ap.add_argument("--durations", type=float, nargs="+", default=None,
                    help="times (s) to read P1 at (default: 1/4, 1/2 and all of the runs' duration)")
    ap.add_argument("--alpha", type=float, default=ALPHA)
    ap.add_argument("--min-range", type=float, default=MIN_RANGE,
                    help="smallest P1 spread (fraction of p_max - p_min) that counts as allocation (default 0.5)")
    cli.add_seed(ap, help="seed of the dip-test jitters")
    args = ap.parse_args(argv)
    cli.setup_logging()
    return cli.guarded("pipelines.sensitivity", lambda: draw(args))


def draw(args) -> int:
    """The figures and numbers of ``main``'s arguments."""
    runs, robots, samples = load(args.store, args.experiment)
    p1 = p1_at(runs, robots, samples, args.durations)
    table, meta = summarise(runs, p1, np.random.default_rng(args.seed), args.alpha, args.min_range)
    n = (f"{meta['n_bimodal']} of {meta['n_cells']} cells bimodal at alpha = {args.alpha:g}, "
         f"{meta['n_allocation']} also with a P1 spread >= {args.min_range:g}")
    figs = {
        "dip": plot(table, meta, "dip_pvalue", f"{args.experiment}: is the final P1 bimodal? dip-test p-value, "
                                               f"* below {args.alpha:g}, hatched: P1 spread < {args.min_range:g} of "
                                               f"[p_min, p_max]\n{n}; red: the paper's parameters"),
        "foragers": plot(table, meta, "forager_fraction", f"{args.experiment}: forager fraction (P1 above the run's "
                                                          f"midpoint); red: the paper's parameters"),
    }
    for kind, fig in figs.items():
        log.info("figure: %s", plotting.save(fig, args.out / f"sensitivity_{kind}_{args.experiment}.png"))
    for path in write(table, meta, args.out, args.experiment):
        log.info("numbers: %s", path)
    log.info("%s", n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
