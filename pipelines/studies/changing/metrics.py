"""The changing environments study from the store: the per-phase oracle's P1 (from the adaptation
study's held-out grid), the energy of every run per window and accounting, the best single fixed
P1, and per schedule and allocation the cumulative energy, the dynamic regret, the gap closed and
the recovery after each change, with run-bootstrap intervals and Holm-corrected verdicts.

Definitions (docs/analysis.md, "When the environment changes"):

- **energy** of a run under an accounting: the nest's E(T) - E0 (``forage.measures.energy``, through
  ``efficiency.with_energy``), summed over its windows (``windows``: every ``EVERY`` s and at the
  schedule's change times, ``efficiency.edges``); its **rate** in a window: energy / window length.
- **dynamic regret** of an allocation: the oracle's mean energy minus its own (signed: < 0 where it
  beats the oracle); **relative regret**: regret / (E_oracle - E_none), E_none = -c_r x the
  schedule's active robot-seconds (nobody forages), reported apart (null) where that is <= 0.
- **gap closed**: (E_a - E_best_fixed) / (E_oracle - E_best_fixed), null where the 95 % interval of
  E_oracle - E_best_fixed holds 0 (no gap to close; ``gap_defined``).
- **recovery** after a change at c (phase [c, c')): at each window edge t in (c, c'], the rate of
  the allocation's mean energy over [s, t], s the largest edge <= max(c, t - ``SLIDE``), against the
  oracle's over the same window; recovered at the first t with rate_a >= rate_oracle - tol, the
  recovery time t - c (NaN: never within the phase). tol = ``TOLERANCE`` x the spread (max - min) of
  the oracle's mean rates over the schedule's phases: a share of how much the environment moves the
  best achievable rate, meaningful where that rate is zero or negative (a phase where no foraging
  pays), unlike a share of the rate itself.
"""
from __future__ import annotations

import json
import math
from typing import Optional

import numpy as np
import pandas as pd

from forage import store
from forage.measures import ACCOUNTINGS

from ...analyses import efficiency
from ...base.load import MissingData
from ...stats import bootstrap, pvalues
from ...stats.pvalues import ALPHA
from ..adaptation import design as adesign
from ..adaptation import gain as again
from .design import ALLOCATIONS, EXPERIMENT, SPEED, Schedule

EVERY = 60.0           # s: the windows of windows.parquet and of the rate figure
SLIDE = 120.0          # s: the sliding window of the recovery
TOLERANCE = 0.1        # share of the spread of the oracle's phase rates
BOOTSTRAP = 2000
REFERENCES = ("oracle", "best_fixed")
RUN_HINT = "python -m pipelines.changing run"


def _adaptation_cells(root) -> pd.DataFrame:
    try:
        runs = store.read(root, "runs", filters=[("experiment", "==", adesign.EXPERIMENT)], columns=["run_id", "config"],
                          strict=True)
    except store.StoreError as e:
        raise MissingData(f"the adaptation study's store {root}: {e}; make it with: python -m pipelines.adaptation run "
                          f"--store {root}") from e
    rows = []
    for rid, c in zip(runs["run_id"], runs["config"]):
        c = json.loads(c)
        sp, lv = c.get("supply") or {}, c["algorithm"]["leave"]
        if (c["algorithm"]["name"] != "threshold" and lv["rule"] == "fixed" and c["seed"] >= adesign.SELECTION_SEED
                and sp.get("name") == "rate" and not isinstance(sp.get("rate"), list) and sp.get("rate") is not None):
            rows.append({"run_id": rid, "config": c, "n_robots": c["swarm"]["robots"], "rate": float(sp["rate"]),
                         "speed": float(c["robot"]["speed"])})
    return pd.DataFrame(rows, columns=["run_id", "config", "n_robots", "rate", "speed"])


def oracle_p1(root, schedules: dict[str, Schedule]) -> tuple[dict, pd.DataFrame]:
    """Each phase's stationary best fixed P1 per accounting: the adaptation study's ``gain.select`` on
    its held-out grid runs at the phase's N, the study's speed and the phase's supply rate, at the
    runs' full duration, the energy of the accounting in place of its net energy.

    Returns:
        ((schedule, accounting) -> [P1 per phase], a frame of the cells: n_robots, rate, accounting, best_p1, duration).
    Raises:
        MissingData: a cell without its full grid in the adaptation study's store (naming the command).
    """
    need = sorted({(p.n_robots, p.rate) for s in schedules.values() for p in s.phases})
    cells = _adaptation_cells(root)
    cells = cells[np.isclose(cells["speed"], SPEED)]
    keep = np.zeros(len(cells), bool)
    for n, r in need:
        keep |= (cells["n_robots"] == n).to_numpy() & np.isclose(cells["rate"], r)
    cells = cells[keep]
    hint = f"make it with: python -m pipelines.adaptation run --store {root}"
    if cells.empty:
        raise MissingData(f"store {root} has no held-out fixed-P1 grid of the adaptation study at the cells {need} "
                          f"(speed {SPEED:g} m/s); {hint}")
    eff = again.table(root, run_ids=list(cells["run_id"]))
    eff = eff[eff["factor"] == adesign.SPAN]
    eff = eff[eff["duration"] == eff.groupby(["n_robots", "supply_rate"])["duration"].transform("max")]
    configs = cells.set_index("run_id")["config"]
    table, out = [], {}
    for acc, costs in ACCOUNTINGS.items():
        e = efficiency.with_energy(eff, costs, configs=configs)
        best = again.select(e.assign(net_energy=e["energy"]))
        for n, r in need:
            b = best[(best["n_robots"] == n) & np.isclose(best["supply_rate"].astype(float), r)]
            if b.empty or int(b["grid_points"].iat[0]) < len(adesign.P1_GRID):
                raise MissingData(f"store {root}: the adaptation study's held-out grid at N = {n}, rate {r:g}/s, "
                                  f"{SPEED:g} m/s is missing or incomplete; {hint}")
            table.append({"n_robots": n, "rate": r, "accounting": acc, "best_p1": float(b["best_p1"].iat[0]),
                          "duration": float(b["duration"].iat[0])})
    t = pd.DataFrame(table)
    for name, s in schedules.items():
        for acc in ACCOUNTINGS:
            out[(name, acc)] = [float(t[(t["n_robots"] == p.n_robots) & np.isclose(t["rate"], p.rate)
                                        & (t["accounting"] == acc)]["best_p1"].iat[0]) for p in s.phases]
    return out, t


def edges(s: Schedule, every: float = EVERY) -> list[float]:
    """The window edges of a schedule's runs: every ``every`` s and its change times."""
    cfg = {"supply": {"schedule": [list(e) for e in s.supply]}, "swarm": {"schedule": [list(e) for e in s.group or ()]},
           "algorithm": {"leave": {}}}
    return efficiency.edges(s.duration, every, cfg)


def windows(root, labels: pd.DataFrame, schedules: dict[str, Schedule], every: float = EVERY) -> pd.DataFrame:
    """Per labelled run (``design.labelled``), window and accounting: the window's delivered, robot-seconds
    out and active, energy and rate. A grid run (accounting '') is given under every accounting; a scored
    run only under its label's.

    Raises:
        MissingData: a run of ``labels`` is not in the store (naming ``RUN_HINT``).
    """
    frames = []
    for name, g in labels.groupby("schedule", sort=False):
        ids = list(dict.fromkeys(g["run_id"]))
        try:
            r = efficiency.read(root, EXPERIMENT, ids, until=edges(schedules[name], every))
        except MissingData as e:
            raise MissingData(f"{e}; the changing environments study's runs are made by: {RUN_HINT} --store {root}") from e
        for acc, costs in ACCOUNTINGS.items():
            w = efficiency.windows(efficiency.with_energy(r, costs), extra=("active_robot_seconds", "energy"))
            lab = g[(g["accounting"] == acc) | (g["accounting"] == "")].drop(columns=["accounting"])
            frames.append(lab.merge(w, on="run_id").assign(accounting=acc))
    out = pd.concat(frames, ignore_index=True)
    out["rate"] = out["energy"] / (out["end"] - out["start"])
    cols = ["schedule", "allocation", "accounting", "role", "seed", "run_id", "start", "end", "delivered",
            "robot_seconds_out", "active_robot_seconds", "energy", "rate"]
    return out[cols + [c for c in out.columns if c not in cols]].sort_values(
        ["schedule", "allocation", "accounting", "seed", "start"]).reset_index(drop=True)


def totals(w: pd.DataFrame) -> pd.DataFrame:
    """Per run and accounting: its cumulative energy and active robot-seconds (sums over its windows)."""
    keys = ["schedule", "allocation", "accounting", "role", "seed", "run_id"]
    extra = ["p1"] if "p1" in w else []
    t = w.groupby(keys, sort=False)[["energy", "active_robot_seconds"]].sum().reset_index()
    if extra:
        t = t.merge(w.drop_duplicates(keys)[keys + extra], on=keys)
    return t


def select(w: pd.DataFrame) -> dict:
    """(schedule, accounting) -> the grid's P1 of the highest mean cumulative energy over the held-out seeds."""
    t = totals(w[w["role"] == "selection"])
    if t.empty:
        raise MissingData(f"no held-out fixed-P1 grid runs of experiment '{EXPERIMENT}'; make them with: {RUN_HINT}")
    means = t.assign(p1=t["p1"].astype(float)).groupby(["schedule", "accounting", "p1"])["energy"].mean()
    return {k: float(g.idxmax()[2]) for k, g in means.groupby(level=[0, 1])}


def _gap_ci(a, b, o, rng, n_boot: int) -> tuple[float, float, float]:
    """(a - b) / (o - b) of the means and its percentile interval, the three groups resampled apart."""
    def mean(x):
        return x[rng.integers(0, len(x), size=(n_boot, len(x)))].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        est = (a.mean() - b.mean()) / (o.mean() - b.mean())
        reps = (mean(a) - mean(b)) / (mean(o) - mean(b))
    ok = reps[np.isfinite(reps)]
    low, high = np.quantile(ok, [0.025, 0.975]) if len(ok) else (math.nan, math.nan)
    return float(est), float(low), float(high)


def summarise(w: pd.DataFrame, seed: int = 0, alpha: float = ALPHA, n_boot: int = BOOTSTRAP) -> pd.DataFrame:
    """One row per schedule, allocation and accounting (scored runs): runs, energy (mean, 95 % CI), regret
    and relative regret against the oracle, the difference to the best fixed P1, per reference the
    two-sided Mann-Whitney p, its Holm adjustment across the schedules (family: accounting, allocation,
    reference) and the verdict ('higher', 'lower': adjusted p < alpha by the sign of the difference of
    the means; else 'no difference'), and the gap closed (module docstring)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 29]))
    t = totals(w[w["role"] == "scored"])
    rows = []
    for (acc, name), g in t.groupby(["accounting", "schedule"], sort=False):
        runs = {a: g[g["allocation"] == a]["energy"].to_numpy(float) for a in g["allocation"].unique()}
        for ref in REFERENCES:
            if ref not in runs:
                raise MissingData(f"schedule {name}: no scored runs of {ref}; make them with: {RUN_HINT}")
        o, b = runs["oracle"], runs["best_fixed"]
        c_r = ACCOUNTINGS[acc].cost_resting
        e_none = -c_r * float(g["active_robot_seconds"].mean())
        gap = bootstrap.two_sample_bootstrap_ci(o, b, np.subtract, rng, n_boot)
        gap_defined = bool(gap["low"] > 0 or gap["high"] < 0)
        for alloc in [a for a in ALLOCATIONS if a in runs]:
            x = runs[alloc]
            m = bootstrap.mean_ci(x, rng, n_boot)
            reg = bootstrap.two_sample_bootstrap_ci(o, x, np.subtract, rng, n_boot)
            diff = bootstrap.two_sample_bootstrap_ci(x, b, np.subtract, rng, n_boot)
            row = {"schedule": name, "allocation": alloc, "accounting": acc, "runs": len(x),
                   "p1": g[g["allocation"] == alloc]["p1"].iat[0] if "p1" in g else None,
                   "energy": m["estimate"], "energy_low": m["low"], "energy_high": m["high"],
                   "oracle_energy": o.mean(), "best_fixed_energy": b.mean(), "none_energy": e_none,
                   "regret": reg["estimate"], "regret_low": reg["low"], "regret_high": reg["high"],
                   "relative_regret": reg["estimate"] / (o.mean() - e_none) if o.mean() - e_none > 0 else math.nan,
                   "vs_best_fixed": diff["estimate"], "vs_best_fixed_low": diff["low"], "vs_best_fixed_high": diff["high"],
                   "vs_oracle_p": pvalues.mann_whitney(x, o), "vs_best_fixed_p": pvalues.mann_whitney(x, b), "gap_defined": gap_defined,
                   "oracle_minus_best_fixed": gap["estimate"], "oracle_minus_best_fixed_low": gap["low"],
                   "oracle_minus_best_fixed_high": gap["high"]}
            est, low, high = _gap_ci(x, b, o, rng, n_boot) if gap_defined else (math.nan,) * 3
            row.update(gap_closed=est, gap_closed_low=low, gap_closed_high=high)
            rows.append(row)
    out = pd.DataFrame(rows)
    for ref in REFERENCES:
        out[f"vs_{ref}_p_holm"] = np.nan
        for _, idx in out.groupby(["accounting", "allocation"]).groups.items():
            out.loc[idx, f"vs_{ref}_p_holm"] = pvalues.holm(out.loc[idx, f"vs_{ref}_p"].to_numpy(float))
        up = out["energy"] > out[f"{ref}_energy"]
        sig = out[f"vs_{ref}_p_holm"] < alpha
        out[f"vs_{ref}_verdict"] = np.where(sig & up, "higher", np.where(sig, "lower", "no difference"))
    out["p1"] = out["p1"].map(lambda p: None if p is None or (isinstance(p, float) and math.isnan(p)) else
                              (" ".join(f"{v:g}" for v in p) if isinstance(p, (tuple, list)) else f"{float(p):g}"))
    return out


def _cumulative(w: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(edges (E+1,), cumulative energy per run at the edges (R, E+1)) of one group's windows."""
    piv = w.pivot_table(index="run_id", columns="end", values="energy", aggfunc="sum").sort_index(axis=1)
    ends = piv.columns.to_numpy(float)
    start = float(w["start"].min())
    return np.concatenate([[start], ends]), np.concatenate([np.zeros((len(piv), 1)), np.cumsum(piv.to_numpy(float), 1)], 1)


def recovery_times(edges_, mean_a, mean_o, phases, tol, slide: float = SLIDE) -> np.ndarray:
    """Recovery time after each change (module docstring) from mean cumulative energies at the edges.

    Args:
        edges_: (E,) ascending window edges, the first 0; mean_a, mean_o: (..., E) mean cumulative energy
            of the allocation and of the oracle at the edges; phases: the schedule's phases; tol: the tolerance.
    Returns:
        (..., len(phases) - 1) seconds after each change (NaN: never within its phase).
    """
    out = np.full(np.shape(mean_a)[:-1] + (len(phases) - 1,), np.nan)
    for k, ph in enumerate(phases[1:]):
        c, stop = ph.start, ph.end
        done = np.zeros(np.shape(mean_a)[:-1], bool)
        for j in np.flatnonzero((edges_ > c + 1e-9) & (edges_ <= stop + 1e-9)):
            t = edges_[j]
            i = int(np.flatnonzero(edges_ <= max(c, t - slide) + 1e-9)[-1])
            ra = (mean_a[..., j] - mean_a[..., i]) / (t - edges_[i])
            ro = (mean_o[..., j] - mean_o[..., i]) / (t - edges_[i])
            hit = ~done & (ra >= ro - tol)
            out[..., k] = np.where(hit, t - c, out[..., k])
            done |= hit
    return out


def tolerance(edges_, mean_o, phases, share: float = TOLERANCE) -> float:
    """``share`` x the spread of the oracle's mean rate over the phases (module docstring)."""
    rates = []
    for ph in phases:
        i, j = int(np.searchsorted(edges_, ph.start - 1e-9)), int(np.searchsorted(edges_, ph.end - 1e-9))
        rates.append((mean_o[j] - mean_o[i]) / (ph.end - ph.start))
    return share * (max(rates) - min(rates))


def recovery(w: pd.DataFrame, schedules: dict[str, Schedule], seed: int = 0, n_boot: int = BOOTSTRAP,
             slide: float = SLIDE, share: float = TOLERANCE) -> pd.DataFrame:
    """One row per schedule, allocation, accounting and change: the recovery time of the allocation's mean
    over runs (NaN: never), the share of the bootstrap replicates (runs of the allocation and of the
    oracle resampled apart) that recover, and the 95 % percentile interval (never counted as +inf:
    a high end of +inf means never at that level), the tolerance. The oracle, the reference, has no row."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 291]))
    sc = w[w["role"] == "scored"]
    rows = []
    for (name, acc), g in sc.groupby(["schedule", "accounting"], sort=False):
        s = schedules[name]
        e_o, cum_o = _cumulative(g[g["allocation"] == "oracle"])
        tol = tolerance(e_o, cum_o.mean(0), s.phases, share)
        boot_o = cum_o[rng.integers(0, len(cum_o), size=(n_boot, len(cum_o)))].mean(1)
        for alloc in [a for a in ALLOCATIONS if a in set(g["allocation"]) and a != "oracle"]:
            e_a, cum_a = _cumulative(g[g["allocation"] == alloc])
            if not np.array_equal(e_a, e_o):
                raise ValueError(f"schedule {name}: the windows of {alloc} and of the oracle differ")
            est = recovery_times(e_a, cum_a.mean(0), cum_o.mean(0), s.phases, tol, slide)
            boot = recovery_times(e_a, cum_a[rng.integers(0, len(cum_a), size=(n_boot, len(cum_a)))].mean(1), boot_o,
                                  s.phases, tol, slide)
            for k, c in enumerate(s.changes):
                b = np.sort(np.where(np.isnan(boot[:, k]), np.inf, boot[:, k]))
                low, high = b[int(0.025 * (n_boot - 1))], b[int(math.ceil(0.975 * (n_boot - 1)))]
                rows.append({"schedule": name, "allocation": alloc, "accounting": acc, "change": k + 1, "at": c,
                             "recovery_s": est[k], "recovered": bool(np.isfinite(est[k])),
                             "recovered_share": float(np.isfinite(b).mean()), "recovery_low": float(low),
                             "recovery_high": float(high), "tolerance": tol, "slide_s": slide})
    return pd.DataFrame(rows)


def rates(w: pd.DataFrame) -> pd.DataFrame:
    """Mean rate over the scored runs per schedule, allocation, accounting and window (for the figure)."""
    sc = w[w["role"] == "scored"]
    return (sc.groupby(["schedule", "allocation", "accounting", "start", "end"], sort=False)["rate"].mean()
            .reset_index().assign(mid=lambda d: (d["start"] + d["end"]) / 2))

