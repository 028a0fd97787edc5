"""When does adaptation pay? The VDR against the best fixed allocation, with crowding and object supply (beyond the paper).

    python -m pipelines.adaptation run --store outputs/store [--seeds 20] [--selection-seeds 3]
    python -m pipelines.adaptation analyse --store outputs/store [--out outputs] [--energy-per-item 100]

The mechanism by which adapting P1 can pay (Labella, Dorigo & Deneubourg 2004, 2006): in a given
environment, interference among the robots out grows with their number, and scarce objects are
shared among more searchers, so each robot-second out yields less; lowering P1 where trips fail
keeps fewer robots out. The design therefore keeps the environment fixed and varies what sets
crowding and scarcity (docs/analysis.md, "When adaptation pays"):

- the paper's Set I in its 3 m square with its 30 + 35 objects (``conf/experiment/adaptation.yaml``,
  composed by Hydra), N = ``N_ROBOTS`` robots, at ``SPEEDS`` (the default 0.1 m/s and 0.3 m/s);
- supply (``SUPPLIES``): the paper's respawn, and ``supply=rate`` at 0.01, 0.05 and 0.25 objects
  per second per type from an empty floor (``supply.initial=0``), scarce to plentiful;
- allocations: ``vdr`` (Algorithm 1) and ``constant`` on the scored seeds 0..``--seeds``-1;
  ``fixed`` at every P1 of ``P1_GRID`` (p_initial = 0.04 among them) on ``--selection-seeds``
  held-out seeds (``SELECTION_SEED`` on), and on the scored seeds at p_initial and at the best
  P1 of each cell and read-out, chosen on the held-out seeds (stage 2 of ``run``);
- every run lasts 5 x the paper's 180 s and is read at 1x and 5x (``FACTORS``) from the same run.

The best fixed P1 maximises the mean net energy E x delivered - robot-seconds out over the
held-out seeds: efficiency alone (items per robot-second out) rises as fewer robots go out, so its
maximum over P1 is the smallest P1 of any grid, not an allocation. The grid's ends are the bounds
of a probability, P1 = 0 (no robot forages: net energy 0, where no foraging pays) and P1 = 1
(every robot out nearly all the time), so the optimum is never outside it; ``gain.parquet`` says
where a bound wins (``best_at_edge``: ``zero``, ``one``) and where the smallest positive P1 does
(``smallest``: the optimum lies between 0 and the next grid value).

Only ``run`` imports the simulator; ``analyse`` reads the store only, through
``pipelines.efficiency``, and writes ``<out>/adaptation/``: ``efficiency.parquet``,
``gain.parquet``, the figures and ``section.md`` ("When adaptation pays" in the report).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import operator
import os
import sys
import time
from typing import Optional, Sequence

import numpy as np
import pandas as pd
from scipy import stats as sps

from forage import store

from . import efficiency, layout, plotting, stats
from .configs import compose, copy, finish
from .load import MissingData

log = logging.getLogger(__name__)

EXPERIMENT = "adaptation"
N_ROBOTS = (2, 5, 10, 15, 25, 40, 60, 80)
SPEEDS = (0.1, 0.3)                       # m/s: the model default, and one faster
SUPPLIES = (("respawn", None), ("rate", 0.01), ("rate", 0.05), ("rate", 0.25))   # rate: objects/s per type
# Fixed P1 per 0.1 s step: both bounds of a probability (0: no robot ever leaves; 1: a robot leaves
# at its first resting step) and mean rests from 2000 s (longer than the run) to 2.5 s (0.04,
# p_initial) and 0.5 s between them.
P1_GRID = (0.0, 0.00005, 0.0002, 0.001, 0.005, 0.02, 0.04, 0.2, 1.0)
ADAPTIVE = ("vdr", "constant")
FACTORS = (1, 5)                          # read-outs, in multiples of the paper's duration
SPAN = max(FACTORS)
SELECTION_SEED = 1000                     # held-out seeds SELECTION_SEED, +1, ...: never scored
SEEDS, SELECTION_SEEDS = 20, 3
ALPHA = 0.05
BOOTSTRAP = 2000
CELL = ["supply", "supply_rate", "n_robots", "speed", "duration"]
# (allocation, baseline) pairs of gain.parquet, each on both metrics.
COMPARISONS = (("vdr", "fixed_p_initial"), ("vdr", "best_fixed"), ("constant", "fixed_p_initial"),
               ("constant", "best_fixed"), ("fixed_p_initial", "best_fixed"))
METRICS = {"efficiency": "ratio", "net_energy": "difference"}
COLUMNS = ["run_id", "experiment", "t", "factor", "supply", "supply_rate", "n_robots", "speed", "duration", "rule",
           "p1_fixed", "seed", "role", "delivered", "robot_seconds_out", "robot_seconds_searching",
           "robot_seconds_returning", "efficiency", "net_energy", "energy_per_item"]


# ---------------------------------------------------------------------------------------------
# The design


def _config(base: dict, root: str, n: int, speed: float, supply, rule: str, p1: Optional[float], seed: int,
            unit: float) -> dict:
    d = copy(base)
    d["swarm"]["robots"] = n
    d["robot"]["speed"] = speed
    name, rate = supply
    if name == "rate":
        d["supply"] = {"name": "rate", "rate": rate, "initial": 0}
    lv = d["algorithm"]["leave"]
    lv["rule"] = rule
    if p1 is not None:
        # A fixed P1 outside the VDR's bounds widens them (the fixed rule never reads them), so
        # P1 = p_initial is exactly Set I's config with rule=fixed.
        lv["p_initial"] = p1
        lv["p_min"], lv["p_max"] = min(lv["p_min"], p1), max(lv["p_max"], p1)
    d["timing"]["duration"] = SPAN * unit
    d["seed"] = seed
    d["store"]["root"] = str(root)
    return d


class Design:
    """The cells and the allocations of the study; ``stage1`` and ``stage2`` give the run configs."""

    def __init__(self, root: str, seeds: int = SEEDS, selection_seeds: int = SELECTION_SEEDS,
                 n_robots: Sequence[int] = N_ROBOTS, speeds: Sequence[float] = SPEEDS, supplies=SUPPLIES,
                 grid: Sequence[float] = P1_GRID, unit: Optional[float] = None):
        self.base = compose(EXPERIMENT)
        self.unit = float(unit) if unit is not None else self.base["timing"]["duration"] / SPAN
        self.root, self.seeds, self.selection = str(root), range(seeds), range(SELECTION_SEED, SELECTION_SEED + selection_seeds)
        self.n_robots, self.speeds, self.supplies, self.grid = list(n_robots), list(speeds), list(supplies), list(grid)
        self.p_initial = float(self.base["algorithm"]["leave"]["p_initial"])
        if self.p_initial not in self.grid:
            raise ValueError(f"P1 grid {self.grid} must contain p_initial {self.p_initial}")

    def cells(self):
        return [(n, v, s) for s in self.supplies for v in self.speeds for n in self.n_robots]

    def _make(self, cell, rule, p1, seeds):
        n, v, s = cell
        return [_config(self.base, self.root, n, v, s, rule, p1, seed, self.unit) for seed in seeds]

    def stage1(self) -> list[dict]:
        """Adaptive rules and fixed P1 = p_initial on the scored seeds; the grid on the held-out ones."""
        out = []
        for cell in self.cells():
            for rule in ADAPTIVE:
                out += self._make(cell, rule, None, self.seeds)
            out += self._make(cell, "fixed", self.p_initial, self.seeds)
            for p1 in self.grid:
                out += self._make(cell, "fixed", p1, self.selection)
        return out

    def stage2(self, best: pd.DataFrame) -> list[dict]:
        """The best fixed P1 of each cell and read-out (``select``) on the scored seeds."""
        out = []
        for cell in self.cells():
            n, v, (name, rate) = cell
            hit = best[_match(best, {"n_robots": n, "speed": v, "supply": name, "supply_rate": rate})]
            for p1 in sorted(set(hit["best_p1"])):
                out += self._make(cell, "fixed", float(p1), self.seeds)
        return out


def run(root: str, seeds: int = SEEDS, selection_seeds: int = SELECTION_SEEDS, n_robots=N_ROBOTS, speeds=SPEEDS,
        supplies=SUPPLIES, unit: Optional[float] = None, n_jobs: Optional[int] = None,
        energy_per_item: float = efficiency.ENERGY_PER_ITEM) -> dict:
    """Stage 1 (adaptive rules, p_initial, the grid on held-out seeds), the selection of the best
    fixed P1 from the store, stage 2 (the best P1 on the scored seeds). Complete runs are skipped."""
    from forage import runs
    from forage.config import from_dict

    start = time.perf_counter()
    design = Design(root, seeds, selection_seeds, n_robots, speeds, supplies, unit=unit)
    jobs = n_jobs or os.cpu_count() or 1
    first = runs.execute([from_dict(d) for d in design.stage1()], n_jobs=jobs)
    ids = [o.run_id for o in first if o.status in ("done", "skipped")]
    best = select(table(root, energy_per_item, run_ids=ids))
    second = runs.execute([from_dict(d) for d in design.stage2(best)], n_jobs=jobs)
    counts = pd.Series([o.status for o in first + second]).value_counts().to_dict()
    counts["seconds"] = round(time.perf_counter() - start, 1)
    return counts


# ---------------------------------------------------------------------------------------------
# From the store


def _labels(config: str) -> dict:
    c = json.loads(config)
    sp = c.get("supply") or {"name": "respawn", "rate": None}     # the paper's supply is not stored
    rate = sp.get("rate")
    if isinstance(rate, list):
        rate = rate[0] if rate[0] == rate[1] else math.nan
    lv = c["algorithm"]["leave"]
    return {"supply": sp["name"], "supply_rate": None if rate is None else float(rate),
            "speed": float(c["robot"]["speed"]), "duration": float(c["timing"]["duration"]), "rule": lv["rule"],
            "p1_fixed": float(lv["p_initial"]) if lv["rule"] == "fixed" else math.nan}


def table(root, energy_per_item: float = efficiency.ENERGY_PER_ITEM, run_ids=None) -> pd.DataFrame:
    """``COLUMNS``: one row per run of the experiment and read-out (1x and 5x the paper's duration)."""
    filters = [("experiment", "==", EXPERIMENT)] + ([("run_id", "in", list(run_ids))] if run_ids is not None else [])
    try:
        runs = store.read(root, "runs", filters=filters, columns=["run_id", "config"], strict=True)
    except store.StoreError as e:
        raise MissingData(f"experiment '{EXPERIMENT}' in {root}: {e}") from e
    if runs.empty:
        raise MissingData(f"store {root} has no runs of experiment '{EXPERIMENT}'; make them with: "
                          f"python -m pipelines.adaptation run --store {root}")
    labels = pd.DataFrame([_labels(c) for c in runs["config"]], index=runs["run_id"])
    frames = []
    for duration, ids in labels.groupby("duration").groups.items():
        until = [duration * f / SPAN for f in FACTORS]
        frames.append(efficiency.read(root, EXPERIMENT, list(ids), until=until, energy_per_item=energy_per_item))
    eff = pd.concat(frames, ignore_index=True).drop(columns=["config"]).merge(labels, left_on="run_id", right_index=True)
    eff["factor"] = (eff["t"] * SPAN / eff["duration"]).round().astype(np.int64)
    eff["role"] = np.where(eff["seed"] >= SELECTION_SEED, "selection", "scored")
    eff["experiment"] = EXPERIMENT
    return eff[COLUMNS].sort_values(["supply", "supply_rate", "speed", "n_robots", "rule", "p1_fixed", "seed", "t"],
                                    na_position="first").reset_index(drop=True)


def _cells(eff: pd.DataFrame):
    return eff.groupby(CELL + ["factor"], dropna=False, sort=True)


def select(eff: pd.DataFrame) -> pd.DataFrame:
    """The best fixed P1 per cell and read-out: the grid value of the highest mean net energy over
    the held-out seeds. Columns: CELL, factor, t, best_p1, best_at_edge ('zero' for P1 = 0, 'one'
    for P1 = 1, 'smallest' for the smallest positive P1, 'lowest' for the lowest of a grid without
    0, 'highest' for the highest of a grid without 1, '' inside), grid_points."""
    rows = []
    sel = eff[(eff["role"] == "selection") & (eff["rule"] == "fixed")]
    for key, g in _cells(sel):
        means = g.groupby("p1_fixed")["net_energy"].mean()
        best = float(means.idxmax())
        grid = np.sort(means.index.to_numpy(float))
        if best == 0.0:
            edge = "zero"
        elif best == 1.0:
            edge = "one"
        elif best == grid[0]:
            edge = "lowest"
        elif best == grid[-1]:
            edge = "highest"
        else:
            edge = "smallest" if grid[0] == 0.0 and best == grid[1] else ""
        rows.append(dict(zip(CELL + ["factor"], key), t=float(g["t"].iloc[0]), best_p1=best, best_at_edge=edge,
                         grid_points=len(grid)))
    if not rows:
        raise MissingData(f"no held-out runs of the fixed-P1 grid in experiment '{EXPERIMENT}'; make them with: "
                          f"python -m pipelines.adaptation run")
    return pd.DataFrame(rows)


def _allocations(g: pd.DataFrame, best_p1: float, p_initial: float) -> dict:
    scored = g[g["role"] == "scored"]
    fixed = scored[scored["rule"] == "fixed"]
    return {"vdr": scored[scored["rule"] == "vdr"], "constant": scored[scored["rule"] == "constant"],
            "fixed_p_initial": fixed[np.isclose(fixed["p1_fixed"], p_initial)],
            "best_fixed": fixed[np.isclose(fixed["p1_fixed"], best_p1)]}


def scored(eff: pd.DataFrame, best: pd.DataFrame, p_initial: float):
    """Per cell and read-out: (key, its row of ``select``, the scored runs of each allocation)."""
    for key, g in _cells(eff):
        b = best[_match(best, dict(zip(CELL + ["factor"], key)))]
        if b.empty:
            raise MissingData(f"cell {dict(zip(CELL + ['factor'], key))}: no held-out fixed-P1 runs")
        b = b.iloc[0]
        yield key, b, _allocations(g, b["best_p1"], p_initial)


def gain(eff: pd.DataFrame, p_initial: float, seed: int = 0, alpha: float = ALPHA,
         best: Optional[pd.DataFrame] = None) -> pd.DataFrame:
    """One row per cell and read-out: mean efficiency and net energy of each allocation; per
    comparison of ``COMPARISONS`` and metric, the ratio (efficiency) or difference (net energy) of
    the means with a run-bootstrap 95 % interval, a two-sided Mann-Whitney p, its Holm adjustment
    across the cells (family: comparison, metric, read-out) and the verdict: 'higher', 'lower'
    (adjusted p < alpha, by the sign of the difference of the means) or 'no difference'; and per
    adaptive rule ``<rule>_gap_closed``: (its net energy - fixed p_initial's) / (best fixed's - fixed
    p_initial's), the share of the gap to the best fixed P1 it closes (null where there is no gap).
    ``best``: ``select(eff)``, computed here if not given."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 16]))
    rows = []
    for key, b, alloc in scored(eff, select(eff) if best is None else best, p_initial):
        row = dict(zip(CELL + ["factor"], key), t=float(b["t"]), best_p1=b["best_p1"], best_at_edge=b["best_at_edge"])
        for name, a in alloc.items():
            if a.empty:
                raise MissingData(f"cell {dict(zip(CELL, key))}: no scored runs of {name}; run: python -m pipelines.adaptation run")
            row[f"runs_{name}"] = len(a)
            row[f"efficiency_{name}"] = a["efficiency"].mean()
            row[f"net_energy_{name}"] = a["net_energy"].mean()
        for a_name, b_name in COMPARISONS:
            for metric, how in METRICS.items():
                x = alloc[a_name][metric].dropna().to_numpy(float)
                y = alloc[b_name][metric].dropna().to_numpy(float)
                ci = stats.two_sample_bootstrap_ci(x, y, operator.truediv if how == "ratio" else operator.sub, rng, BOOTSTRAP)
                same = len(x) and len(y) and np.array_equal(np.sort(x), np.sort(y))
                p = 1.0 if same else (float(sps.mannwhitneyu(x, y, alternative="two-sided").pvalue) if len(x) and len(y) else math.nan)
                c = f"{a_name}_vs_{b_name}_{metric}"
                row.update({f"{c}_{how}": ci["estimate"], f"{c}_low": ci["low"], f"{c}_high": ci["high"], f"{c}_p": p})
        rows.append(row)
    out = pd.DataFrame(rows)
    for a_name, b_name in COMPARISONS:
        for metric, how in METRICS.items():
            c = f"{a_name}_vs_{b_name}_{metric}"
            out[f"{c}_p_holm"] = np.nan
            for f, idx in out.groupby("factor").groups.items():
                out.loc[idx, f"{c}_p_holm"] = stats.holm(out.loc[idx, f"{c}_p"].to_numpy(float))
            up = out[f"efficiency_{a_name}" if metric == "efficiency" else f"net_energy_{a_name}"] > \
                out[f"efficiency_{b_name}" if metric == "efficiency" else f"net_energy_{b_name}"]
            sig = out[f"{c}_p_holm"] < alpha
            out[f"{c}_verdict"] = np.where(sig & up, "higher", np.where(sig, "lower", "no difference"))
    # How much of the gap between the default fixed P1 and the best one a rule closes, in net energy.
    gap = out["net_energy_best_fixed"] - out["net_energy_fixed_p_initial"]
    for a_name in ADAPTIVE:
        closed = (out[f"net_energy_{a_name}"] - out["net_energy_fixed_p_initial"]) / gap
        out[f"{a_name}_gap_closed"] = closed.where(gap > 0)
    return out


def _match(frame: pd.DataFrame, key: dict) -> pd.Series:
    """Rows of ``frame`` at the cell ``key`` (a null supply rate matches null)."""
    m = pd.Series(True, index=frame.index)
    for k, v in key.items():
        if k == "supply":
            m &= frame[k] == v
        elif v is None or (isinstance(v, float) and math.isnan(v)):
            m &= frame[k].isna()
        else:
            m &= np.isclose(frame[k].astype(float), float(v))
    return m


def settle_time(t, p, band: float = 0.1) -> tuple[float, float, float]:
    """(settle time, start, end) of a mean P1 ``p`` sampled at times ``t`` (ascending): end is the
    mean over the last tenth of the run, and the settle time the first sample after which ``p``
    stays within ``band`` x |start - end| of end (0: always within; NaN: outside at the last sample)."""
    end = float(p[t >= 0.9 * t.max()].mean())
    start = float(p[0])
    outside = np.flatnonzero(np.abs(p - end) > band * abs(start - end))
    if outside.size == 0:
        return 0.0, start, end
    if outside[-1] + 1 < len(t):
        return float(t[outside[-1] + 1]), start, end
    return math.nan, start, end


def settle_times(root, eff: pd.DataFrame, band: float = 0.1) -> pd.DataFrame:
    """How long the VDR takes to act: per cell, ``settle_time`` of the mean P1 of its scored vdr
    runs over time. Columns: CELL, settle_s, p1_start, p1_end."""
    vdr = eff[(eff["rule"] == "vdr") & (eff["factor"] == SPAN)]
    rows = []
    for key, g in vdr.groupby(CELL, dropna=False):
        tr = store.read(root, "trajectories", filters=[("experiment", "==", EXPERIMENT), ("run_id", "in", list(g["run_id"]))],
                        columns=["run_id", "t", "p1"], strict=True)
        mean = tr.groupby("t")["p1"].mean()
        settle, start, end = settle_time(mean.index.to_numpy(float), mean.to_numpy(float), band)
        rows.append(dict(zip(CELL, key), settle_s=settle, p1_start=float(start), p1_end=float(end)))
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------------------
# Figures, section


def supply_label(supply: str, rate) -> str:
    return "respawn" if supply == "respawn" else f"rate {rate:g}/s"


def _order(eff: pd.DataFrame) -> list[str]:
    keys = eff[["supply", "supply_rate"]].drop_duplicates()
    keys = keys.assign(o=keys["supply_rate"].fillna(np.inf)).sort_values("o")
    return [supply_label(s, r) for s, r in zip(keys["supply"], keys["supply_rate"])]


def tidy(eff: pd.DataFrame, best: pd.DataFrame, p_initial: float) -> pd.DataFrame:
    """The scored runs of the four allocations, one row per run and read-out, labelled."""
    parts = [a.assign(allocation=name.replace("_", " "))
             for _, _, alloc in scored(eff, best, p_initial) for name, a in alloc.items()]
    out = pd.concat(parts, ignore_index=True)
    out["supply_label"] = [supply_label(s, r) for s, r in zip(out["supply"], out["supply_rate"])]
    return out


def plot_efficiency(t: pd.DataFrame, metric: str, factor: int):
    """``metric`` against N per supply (columns) and speed (rows) at one read-out; the best fixed
    allocation as a grey band (its 95 % interval over runs)."""
    import seaborn as sns

    d = t[t["factor"] == factor].dropna(subset=[metric])
    grid = sns.relplot(data=d[d["allocation"] != "best fixed"], x="n_robots", y=metric, hue="allocation",
                       style="allocation", col="supply_label", row="speed", kind="line", markers=True,
                       errorbar=("ci", 95), n_boot=BOOTSTRAP, seed=0, height=2.8, aspect=1.1,
                       col_order=_order(d), facet_kws={"sharey": False})
    for (speed, sup), ax in grid.axes_dict.items():
        g = d[(d["allocation"] == "best fixed") & np.isclose(d["speed"], speed) & (d["supply_label"] == sup)]
        sns.lineplot(data=g, x="n_robots", y=metric, ax=ax, color="0.55", errorbar=("ci", 95), n_boot=BOOTSTRAP,
                     seed=0, err_kws={"alpha": 0.35}, lw=0.8, legend=False)
        ax.set_xscale("log")
        ns = sorted(d["n_robots"].unique())
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
    grid.set_titles("{row_name} m/s, {col_name}")
    grid.set_axis_labels("robots N (3 m arena)", {"efficiency": "items per robot-second out",
                                                  "net_energy": "net energy (robot-seconds)"}[metric])
    grid.figure.suptitle(f"{metric.replace('_', ' ')} at {factor}x the paper's duration; grey band: best fixed P1 "
                         f"(held-out selection), mean and 95 % CI over runs", y=1.03)
    return grid.figure


def plot_map(gain_: pd.DataFrame, order: list[str]):
    """vdr / best fixed efficiency ratio and net-energy verdict over N x supply, per speed and read-out."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    d = gain_.assign(supply_label=[supply_label(s, r) for s, r in zip(gain_["supply"], gain_["supply_rate"])])
    c = "vdr_vs_best_fixed_efficiency"
    mark = {"higher": "+", "lower": "-", "no difference": ""}
    d["text"] = [f"{r:.2f}{mark[v]}" for r, v in zip(d[f"{c}_ratio"], d["vdr_vs_best_fixed_net_energy_verdict"])]

    def heat(data, **kw):
        m = data.pivot(index="supply_label", columns="n_robots", values=f"{c}_ratio").reindex(order)
        txt = data.pivot(index="supply_label", columns="n_robots", values="text").reindex(order)
        sns.heatmap(m, annot=txt, fmt="", cmap="RdBu", center=1.0, vmin=0.5, vmax=1.5, cbar=False,
                    annot_kws={"fontsize": 7}, ax=plt.gca())

    grid = sns.FacetGrid(d, row="factor", col="speed", height=2.8, aspect=1.5)
    grid.map_dataframe(heat)
    grid.set_titles("read at {row_name}x the paper's duration, {col_name} m/s")
    grid.set_axis_labels("robots N", "supply")
    grid.figure.suptitle("efficiency of vdr / best fixed P1 (colour, number); net energy of vdr against the best "
                         "fixed P1: + higher, - lower (Holm-adjusted Mann-Whitney, alpha 0.05); blank: the best fixed P1 is 0 "
                       "(no robot out, efficiency undefined)", y=1.05, fontsize=9)
    return grid.figure


def _where(rows: pd.DataFrame) -> str:
    if rows.empty:
        return "none"
    parts = []
    for (speed, lab), g in rows.groupby(["speed", "supply_label"], sort=False):
        parts.append(f"{lab} at {speed:g} m/s (N = {', '.join(str(n) for n in sorted(g['n_robots']))})")
    return "; ".join(parts)


NAMES = {"vdr": "the VDR", "constant": "the constant-delta rule", "fixed_p_initial": "fixed P1 = p_initial",
         "best_fixed": "the best fixed P1"}


def section(gain_: pd.DataFrame, settle: pd.DataFrame, paper_duration: float) -> str:
    """Markdown of "When adaptation pays": one computed sentence per comparison and metric."""
    d = gain_.assign(supply_label=[supply_label(s, r) for s, r in zip(gain_["supply"], gain_["supply_rate"])])
    n_cells = d.groupby("factor").size().max()
    lines = ["## When adaptation pays", "",
             f"`make adaptation`: Set I in its fixed 3 m arena, {d['n_robots'].nunique()} group sizes "
             f"(N = {', '.join(str(n) for n in sorted(d['n_robots'].unique()))}), {d['speed'].nunique()} speeds, "
             f"{d[['supply', 'supply_rate']].drop_duplicates().shape[0]} supplies: {n_cells} cells, read at "
             + " and ".join(f"{f}x ({f * paper_duration:g} s)" for f in sorted(d['factor'].unique()))
             + ". The best fixed P1 maximises the mean net energy on held-out seeds; every comparison is on the "
             "scored seeds, two-sided Mann-Whitney per cell, Holm-adjusted across the cells (alpha "
             f"{ALPHA}). Method: docs/analysis.md, \"When adaptation pays\".", ""]
    for f, g in d.groupby("factor"):
        lines += [f"### At {f}x the paper's duration ({f * paper_duration:g} s)", ""]
        for a_name, b_name in COMPARISONS:
            for metric in METRICS:
                v = g[f"{a_name}_vs_{b_name}_{metric}_verdict"]
                hi, lo = g[v == "higher"], g[v == "lower"]
                how = METRICS[metric]
                est = g[f"{a_name}_vs_{b_name}_{metric}_{how}"]
                lines.append(f"- {NAMES[a_name]} against {NAMES[b_name]}, {metric.replace('_', ' ')}: higher in "
                             f"{len(hi)} of {len(g)} cells, lower in {len(lo)}, no detectable difference in "
                             f"{len(g) - len(hi) - len(lo)} ({how} of the means from {est.min():.3g} to {est.max():.3g}, "
                             f"median {est.median():.3g}). Higher: {_where(hi)}. Lower: {_where(lo)}.")
        for a_name in ADAPTIVE:
            closed = g[f"{a_name}_gap_closed"].dropna()
            if len(closed):
                lines.append(f"- Of the gap in net energy between fixed P1 = p_initial and the best fixed P1, "
                             f"{NAMES[a_name]} closes a median {100 * closed.median():.0f} % over the {len(closed)} "
                             f"cells with a gap (quartiles {100 * closed.quantile(0.25):.0f} % and "
                             f"{100 * closed.quantile(0.75):.0f} %).")
        at = lambda e: g[g["best_at_edge"] == e]
        lines.append(f"- The best fixed P1 is 0 (no fixed allocation makes foraging pay) in {len(at('zero'))} of "
                     f"{len(g)} cells ({_where(at('zero'))}); 1 (everyone out) in {len(at('one'))} ({_where(at('one'))}); "
                     f"the smallest positive P1 of the grid in {len(at('smallest'))} ({_where(at('smallest'))}); "
                     f"an end of a grid without the bounds in {len(at('lowest')) + len(at('highest'))}.")
        lines.append("")
    s = settle.dropna(subset=["settle_s"])
    if len(s):
        lines += [f"How long adaptation takes: the mean P1 of the VDR runs settles (stays within 10 % of its distance "
                  f"from its final level) after a median of {s['settle_s'].median():.0f} s over the cells (range "
                  f"{s['settle_s'].min():.0f}-{s['settle_s'].max():.0f} s; the paper's duration is {paper_duration:g} s); "
                  f"it never settles within the run in {settle['settle_s'].isna().sum()} cells.", ""]
    lines += ["![efficiency against N](../adaptation/efficiency.png)", "",
              "![net energy against N](../adaptation/net_energy.png)", "",
              "![vdr / best fixed over N x supply](../adaptation/map.png)", ""]
    return "\n".join(lines) + "\n"


def analyse(root, out, energy_per_item: float = efficiency.ENERGY_PER_ITEM, seed: int = 0) -> dict:
    """efficiency.parquet, gain.parquet, the figures and section.md in ``<out>/adaptation``."""
    d = layout.adaptation_dir(out)
    d.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    eff = table(root, energy_per_item)
    p_initial = float(compose(EXPERIMENT)["algorithm"]["leave"]["p_initial"])
    best = select(eff)
    g = gain(eff, p_initial, seed=seed, best=best)
    settle = settle_times(root, eff)
    g = g.merge(settle[CELL + ["settle_s"]], on=CELL, how="left")
    paths = {"efficiency": d / "efficiency.parquet", "gain": d / "gain.parquet"}
    for name, frame in (("efficiency", eff), ("gain", g)):
        tmp = paths[name].with_name(f".{paths[name].name}.tmp")
        frame.to_parquet(tmp, index=False)
        tmp.replace(paths[name])
    t = tidy(eff, best, p_initial)
    paths["efficiency_figure"] = plotting.save(plot_efficiency(t, "efficiency", SPAN), d / "efficiency.png")
    paths["net_energy_figure"] = plotting.save(plot_efficiency(t, "net_energy", SPAN), d / "net_energy.png")
    paths["map"] = plotting.save(plot_map(g, _order(eff)), d / "map.png")
    md = section(g, settle, eff["duration"].max() / SPAN)
    paths["section"] = d / "section.md"
    tmp = d / ".section.md.tmp"
    tmp.write_text(md)
    tmp.replace(paths["section"])
    log.info("adaptation: %d rows analysed into %s in %.1f s", len(eff), d, time.perf_counter() - start)
    return paths


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.adaptation", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate and store the design (complete runs skipped)")
    r.add_argument("--store", default="outputs/store")
    r.add_argument("--seeds", type=int, default=SEEDS, help="scored seeds per allocation and cell")
    r.add_argument("--selection-seeds", type=int, default=SELECTION_SEEDS, help="held-out seeds of the P1 grid")
    r.add_argument("--n-robots", type=int, nargs="+", default=list(N_ROBOTS))
    r.add_argument("--speeds", type=float, nargs="+", default=list(SPEEDS))
    r.add_argument("--supplies", nargs="+", default=None,
                   help="respawn and/or rate:R (objects/s per type); default: respawn rate:0.01 rate:0.05 rate:0.25")
    r.add_argument("--paper-duration", type=float, default=None, help="unit of the read-outs in s (default 180); runs last 5 x it")
    r.add_argument("--n-jobs", type=int, default=None, help="worker processes (default: every core)")
    for p in (r, sub.add_parser("analyse", help="efficiency, gain, figures and the report section from the store")):
        p.add_argument("--energy-per-item", type=float, default=efficiency.ENERGY_PER_ITEM,
                       help="E, robot-seconds out repaid by one item (default: %(default)s)")
    a = sub.choices["analyse"]
    a.add_argument("--store", default="outputs/store")
    a.add_argument("--out", default="outputs", help="output root; writes <out>/adaptation/")
    a.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("forage").setLevel(logging.WARNING)
    supplies = SUPPLIES
    if args.command == "run" and args.supplies:
        try:
            supplies = [("respawn", None) if s == "respawn" else ("rate", float(s.split(":", 1)[1])) for s in args.supplies]
        except (IndexError, ValueError):
            ap.error(f"--supplies: give respawn or rate:R, got {args.supplies}")
    return finish("adaptation", args.command,
                  lambda: run(args.store, args.seeds, args.selection_seeds, args.n_robots, args.speeds, supplies,
                              args.paper_duration, args.n_jobs, args.energy_per_item),
                  lambda: analyse(args.store, args.out, args.energy_per_item, args.seed))


if __name__ == "__main__":
    sys.exit(main())
