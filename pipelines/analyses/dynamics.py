"""How does allocation unfold in time? (beyond the paper)

Three views from the ``trajectories`` samples and the ``events`` log:

- P1(t) of every robot of one run (the lowest seed);
- the number of foragers over time: the paper's rule (P1 above the run's midpoint) applied at
  every sampled time, over all runs, and how often a robot's status at half time is its final one;
- cumulative deliveries per object type over time (``arrive`` events that carry an object),
  cross-checked against the per-run totals of the ``runs`` table.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..base import plotting
from ..base.events import delivering
from ..base.load import Experiment
from . import classify

FRACTIONS = (0.25, 0.5, 0.75, 1.0)


def _at_fractions(times: np.ndarray, duration: float) -> list[float]:
    """The sampled times nearest to each fraction of the duration."""
    return [float(times[np.argmin(np.abs(times - f * duration))]) for f in FRACTIONS]


def forager_series(traj: pd.DataFrame) -> pd.DataFrame:
    """Forager status at every sample: columns run_id, seed, robot, step, t, p1, forager."""
    return traj[["run_id", "seed", "robot", "step", "t", "p1"]].assign(forager=classify.foragers(traj, "p1", ["run_id", "step"]))


def summarise_p1(exp: Experiment) -> dict:
    """Spread of P1 across the robots of a run over time, averaged over runs."""
    tr = exp.trajectories
    sd = tr.groupby(["run_id", "t"], sort=False)["p1"].std(ddof=1).groupby(level="t").mean()
    rng_ = tr.groupby(["run_id", "t"], sort=False)["p1"].agg(lambda v: v.max() - v.min()).groupby(level="t").mean()
    times = _at_fractions(sd.index.to_numpy(float), exp.config["timing"]["duration"])
    return {
        "seed_shown": exp.seeds[0], "run_id_shown": exp.runs["run_id"].iloc[0], "times": times,
        "sd_across_robots": [float(sd.loc[t]) for t in times], "range_across_robots": [float(rng_.loc[t]) for t in times],
    }


def summarise_foragers(exp: Experiment) -> dict:
    """Foragers per run over time (mean and 10-90 % band) and the stability of the status."""
    fs = forager_series(exp.trajectories)
    per = fs.groupby(["run_id", "t"], sort=False)["forager"].sum().unstack("t")
    times = _at_fractions(per.columns.to_numpy(float), exp.config["timing"]["duration"])
    half, last = times[1], float(per.columns.max())
    st = fs[fs["t"].isin([half, last])].pivot_table(index=["run_id", "robot"], columns="t", values="forager", aggfunc="first")
    return {
        "times": times, "mean": [float(per[t].mean()) for t in times],
        "q10": [float(per[t].quantile(0.1)) for t in times], "q90": [float(per[t].quantile(0.9)) for t in times],
        "status_agreement_half_vs_end": float((st[half] == st[last]).mean()),
    }


def delivery_series(exp: Experiment) -> pd.DataFrame:
    """Cumulative deliveries per run, type and sampled time: columns run_id, t, type, delivered."""
    ev = exp.events
    d = ev[delivering(ev)]
    grid = np.sort(exp.trajectories["t"].unique())
    rows = []
    for rid in exp.runs["run_id"]:
        dr = d[d["run_id"] == rid]
        for k in (1, 2):
            tk = np.sort(dr.loc[dr["object_type"] == k, "t"].to_numpy(float))
            rows.append(pd.DataFrame({"run_id": rid, "t": grid, "type": k,
                                      "delivered": np.searchsorted(tk, grid + 1e-9, side="right")}))
    return pd.concat(rows, ignore_index=True)


def _per_minute(count: float, seconds: float) -> float:
    """A rate per minute; NaN over an empty interval (a run sampled only at its start and end)."""
    return float(count / (seconds / 60)) if seconds > 0 else float("nan")


def summarise_deliveries(exp: Experiment) -> dict:
    """Deliveries per type per run, their rate in each half, and agreement with the runs table."""
    ser = delivery_series(exp)
    end = ser["t"].max()
    half = ser.loc[(ser["t"] - end / 2).abs().idxmin(), "t"]
    out = {"duration": float(end)}
    for k in (1, 2):
        s = ser[ser["type"] == k]
        tot = s[s["t"] == end].set_index("run_id")["delivered"].reindex(exp.runs["run_id"])
        at_half = s[s["t"] == half].set_index("run_id")["delivered"].reindex(exp.runs["run_id"])
        out[f"type{k}"] = {
            "per_run": [int(v) for v in tot], "mean": float(tot.mean()),
            "rate_per_min_first_half": _per_minute(at_half.mean(), half),
            "rate_per_min_second_half": _per_minute((tot - at_half).mean(), end - half),
        }
        out[f"type{k}"]["matches_runs_table"] = bool((tot.to_numpy() == exp.runs[f"delivered_{k}"].to_numpy()).all())
    return out


def plot_p1(exp: Experiment, caption: str):
    """P1(t) of every robot of the lowest-seed run."""
    rid = exp.runs["run_id"].iloc[0]
    tr = exp.trajectories[exp.trajectories["run_id"] == rid]
    lv = exp.leave
    fig, ax = plotting.figure(size=(8, 4))
    last = tr[tr["step"] == tr["step"].max()]
    forager = classify.foragers(last, "p1", "run_id").set_axis(last["robot"])
    for robot, g in tr.groupby("robot"):
        ax.plot(g["t"], g["p1"], lw=1, color="tab:orange" if forager[robot] else "tab:purple", alpha=0.8)
    for v, style in ((lv["p_min"], ":"), (lv["p_max"], ":"), (lv["p_initial"], "--")):
        ax.axhline(v, color="k", ls=style, lw=0.8)
    ax.plot([], [], color="tab:orange", label="forager at the end")
    ax.plot([], [], color="tab:purple", label="loafer at the end")
    ax.legend(loc="upper left", fontsize=9)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("$P_1$")
    ax.set_title(f"{caption} ({exp.name}, seed {exp.seeds[0]})", fontsize=11)
    return fig


def plot_foragers(exp: Experiment, summary: dict, caption: str):
    """Mean foragers per run over time with the 10-90 % band over runs."""
    fs = forager_series(exp.trajectories)
    per = fs.groupby(["run_id", "t"], sort=False)["forager"].sum().unstack("t")
    t = per.columns.to_numpy(float)
    fig, ax = plotting.figure(size=(8, 4))
    ax.fill_between(t, per.quantile(0.1).to_numpy(), per.quantile(0.9).to_numpy(), color="tab:blue", alpha=0.2,
                    label="10-90 % of runs")
    ax.plot(t, per.mean().to_numpy(), color="tab:blue", label=f"mean over {exp.n_runs} runs")
    ax.set_ylim(0, exp.n_robots)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("foragers in a run")
    ax.legend(loc="lower right", fontsize=9)
    ax.set_title(f"{caption} ({exp.name}); status at t/2 = final for "
                 f"{100 * summary['status_agreement_half_vs_end']:.0f} % of robots", fontsize=10)
    return fig


def plot_deliveries(exp: Experiment, caption: str):
    """Mean cumulative deliveries of each type over time, with the 10-90 % band over runs."""
    ser = delivery_series(exp)
    fig, ax = plotting.figure(size=(8, 4))
    for k in (1, 2):
        s = ser[ser["type"] == k].pivot(index="t", columns="run_id", values="delivered")
        t = s.index.to_numpy(float)
        c = plotting.OBJECT_COLOURS[k]
        ax.fill_between(t, s.quantile(0.1, axis=1), s.quantile(0.9, axis=1), color=c, alpha=0.2)
        ax.plot(t, s.mean(axis=1), color=c, label=f"type {k} ({exp.config['swarm']['objects'][k - 1]} on the floor)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("objects delivered (cumulative)")
    ax.legend(loc="upper left", fontsize=9)
    ax.set_title(f"{caption} ({exp.name}; mean and 10-90 % of runs)", fontsize=11)
    return fig
