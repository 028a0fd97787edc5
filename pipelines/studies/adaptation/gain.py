"""The adaptation study from the store: the efficiency table (``analyses.efficiency`` at each
read-out, with the nest's risk of running dry), the best fixed P1 of each cell (chosen on the
held-out seeds), the gains of each allocation against the baselines, the dry risk per allocation
(``dry``) and how long the VDR takes to settle."""
from __future__ import annotations

import json
import math
import operator
from typing import Optional

import numpy as np
import pandas as pd

from forage import store

from ...analyses import efficiency
from ...base.load import MissingData
from ...stats import bootstrap, pvalues
from ...stats.pvalues import ALPHA
from .design import (ADAPTIVE, BOOTSTRAP, CELL, COLUMNS, COMPARISONS, EXPERIMENT, FACTORS, METRICS, SELECTION_SEED,
                     SPAN, THRESHOLDS, cell_rows, threshold_allocation)


def _labels(config: str) -> dict:
    c = json.loads(config)
    sp = c.get("supply") or {"name": "respawn", "rate": None}     # the paper's supply is not stored
    rate = sp.get("rate")
    if isinstance(rate, list):
        rate = rate[0] if rate[0] == rate[1] else math.nan
    lv = c["algorithm"]["leave"]
    # algorithm=threshold has no P1 (its leave block is the experiment's, unread): its allocation.
    rule = threshold_allocation(c["algorithm"]["threshold"]) if c["algorithm"]["name"] == "threshold" else lv["rule"]
    return {"supply": sp["name"], "supply_rate": None if rate is None else float(rate),
            "speed": float(c["robot"]["speed"]), "duration": float(c["timing"]["duration"]), "rule": rule,
            "p1_fixed": float(lv["p_initial"]) if rule == "fixed" else math.nan}


def table(root, energy_per_item: float = efficiency.ENERGY_PER_ITEM, run_ids=None) -> pd.DataFrame:
    """``COLUMNS``: one row per run of the experiment and read-out (1x and 5x the paper's duration),
    the nest's dry risk in the window up to the read-out (``efficiency.dry_risk``) included."""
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
        e = efficiency.read(root, EXPERIMENT, list(ids), until=until, energy_per_item=energy_per_item)
        dry = efficiency.read_dry(root, EXPERIMENT, list(ids), until).rename(columns={"sample_s": "nest_sample_s"})
        e["factor"] = (e["t"] * SPAN / duration).round().astype(np.int64)
        dry["factor"] = (dry.pop("until") * SPAN / duration).round().astype(np.int64)
        frames.append(e.merge(dry, on=["run_id", "factor"], how="left", validate="one_to_one"))
    eff = pd.concat(frames, ignore_index=True).drop(columns=["config"]).merge(labels, left_on="run_id", right_index=True)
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
            "best_fixed": fixed[np.isclose(fixed["p1_fixed"], best_p1)],
            **{name: scored[scored["rule"] == name] for name in THRESHOLDS}}


def scored(eff: pd.DataFrame, best: pd.DataFrame, p_initial: float):
    """Per cell and read-out: (key, its row of ``select``, the scored runs of each allocation)."""
    for key, g in _cells(eff):
        b = best[cell_rows(best, dict(zip(CELL + ["factor"], key)))]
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
    adaptive rule and threshold allocation ``<rule>_gap_closed``: (its net energy - fixed p_initial's) / (best fixed's - fixed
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
                ci = bootstrap.two_sample_bootstrap_ci(x, y, operator.truediv if how == "ratio" else operator.sub, rng, BOOTSTRAP)
                p = pvalues.mann_whitney(x, y)
                c = f"{a_name}_vs_{b_name}_{metric}"
                row.update({f"{c}_{how}": ci["estimate"], f"{c}_low": ci["low"], f"{c}_high": ci["high"], f"{c}_p": p})
        rows.append(row)
    out = pd.DataFrame(rows)
    for a_name, b_name in COMPARISONS:
        for metric, how in METRICS.items():
            c = f"{a_name}_vs_{b_name}_{metric}"
            out[f"{c}_p_holm"] = np.nan
            for f, idx in out.groupby("factor").groups.items():
                out.loc[idx, f"{c}_p_holm"] = pvalues.holm(out.loc[idx, f"{c}_p"].to_numpy(float))
            up = out[f"efficiency_{a_name}" if metric == "efficiency" else f"net_energy_{a_name}"] > \
                out[f"efficiency_{b_name}" if metric == "efficiency" else f"net_energy_{b_name}"]
            sig = out[f"{c}_p_holm"] < alpha
            out[f"{c}_verdict"] = np.where(sig & up, "higher", np.where(sig, "lower", "no difference"))
    # How much of the gap between the default fixed P1 and the best one a rule closes, in net energy.
    gap = out["net_energy_best_fixed"] - out["net_energy_fixed_p_initial"]
    for a_name in ADAPTIVE + tuple(THRESHOLDS):
        closed = (out[f"net_energy_{a_name}"] - out["net_energy_fixed_p_initial"]) / gap
        out[f"{a_name}_gap_closed"] = closed.where(gap > 0)
    return out


DRY = ["runs", "dry_fraction_mean", "ever_dry_share", "first_dry_median_s", "nest_energy_mean", "nest_sample_s"]


def dry(eff: pd.DataFrame, best: pd.DataFrame, p_initial: float) -> pd.DataFrame:
    """The nest's risk of running dry per cell, read-out and allocation (the scored runs of
    ``scored``). Columns: CELL, factor, allocation, ``DRY``: the mean over the runs of the share of
    the window dry, the share of the runs (seeds) ever dry in it, the median first time dry over
    the runs that ran dry (NaN: none did), the mean nest energy at the read-out, the sampling
    interval (the resolution of all of them)."""
    rows = []
    for key, _, alloc in scored(eff, best, p_initial):
        for name, a in alloc.items():
            rows.append(dict(zip(CELL + ["factor"], key), allocation=name, runs=len(a),
                             dry_fraction_mean=a["dry_fraction"].mean(), ever_dry_share=a["first_dry_s"].notna().mean(),
                             first_dry_median_s=a["first_dry_s"].median(), nest_energy_mean=a["nest_energy"].mean(),
                             nest_sample_s=a["nest_sample_s"].max()))
    return pd.DataFrame(rows, columns=CELL + ["factor", "allocation"] + DRY)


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
