"""Does a robot's P1 drift as its trip success rate predicts? (beyond the paper)

    python -m pipelines.drift --store outputs/store --experiment set1 [--out outputs/figures]

For every robot of every run: q, its trip success probability, estimated from its events as
deliveries / (deliveries + timeouts) (``arrive`` events carrying an object; ``timeout``
events); the observed drift of P1 per completed trip, (p1_final - p1_initial) / trips; and two
predictions of that drift, both computed by the run's own P1 rule (``algorithm.leave.rule`` of
the stored config, ``vdr`` when absent), the ``forage.rules`` function the simulator applied:

- ``predicted``: the stationary drift, the expected change of P1 per trip for trips that
  succeed independently with probability q, with no bounds. Before a trip the rule's counters
  hold the current run of outcomes: m successes with probability (1 - q) q^m, m failures with
  probability q (1 - q)^m (m >= 1); the rule is applied to every such state for a success and
  for a failure and the steps are weighted (the sum truncated where the weights vanish). For
  the VDR (paper Sec. IV-A, Algorithm 1) this is the analytic formula::

      E[dP1 per trip] = delta * (q / (1 - q) - (1 - q) / q)

  A success adds delta times the current run of successes, whose mean length given a success is
  1 / (1 - q) (a geometric run); a failure subtracts delta times the current run of failures,
  of mean 1 / q. Hence q * delta / (1 - q) - (1 - q) * delta / q. Zero at q = 1/2.
  (tests/test_drift.py holds the computed drift to it, and to delta (2q - 1) for ``constant``.)
- ``predicted_bounded``: the same independent-trials model simulated with the rule exactly as
  the simulator applies it (bounds p_min, p_max; counters from 0; the robot's own number of
  trips), averaged over seeded replicates. It keeps every assumption but the three listed last
  below, so the gap between the two predictions shows what the bounds and the short run cost.

Assumptions of the analytic formula, and where it breaks:

- Trips are independent with one constant q. Crowding, the object layout and (modified
  algorithm, Sec. IV-B) the assigned type, which changes as P_obj-1 and P_obj-2 learn, make q
  vary in time; q is also estimated from the same trips it predicts (in-sample).
- No bounds. A robot pinned at p_max keeps succeeding but P1 stops moving (and likewise at
  p_min), so its observed drift is far below the formula's; with the paper's parameters many
  robots end at a bound, so this is the main failure of the formula.
- Stationary runs: the mean run length 1 / (1 - q) is reached only after many trips; counters
  start at 0, and a robot makes a few dozen trips at most in a trial.
- q near 0 or 1: the formula diverges (-inf at q = 0, +inf at q = 1). A robot whose trips all
  failed or all succeeded has no stationary run length and no prediction (NaN; the VDR's
  formula gives -inf and +inf): it is counted (``q_is_0``, ``q_is_1``) and left out of the
  correlations of the stationary prediction; the bounded prediction is finite for every robot.

Outputs: ``drift_<experiment>.png`` (predicted against observed, both predictions) and
``drift_<experiment>.json`` (correlations, counts) in ``--out`` (default outputs/figures).
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd
from scipy import stats as sps

from forage import rules

from ..analyses import streaks
from ..base import cli, files, plotting, text
from ..base.load import Experiment, load
from ..stats import rule_replay

log = logging.getLogger(__name__)
REPLICATES = 400
CHUNK = 256  # robots simulated at once by bounded_drift, weighted at once by stationary_drift
MIN_TRIPS = 5
RUN_BLOCK = 1024        # run lengths m evaluated at once by stationary_drift
RUN_WEIGHT_TOL = 1e-18  # stationary_drift stops once m * (weight of a run of m) is below this,
MAX_RUN = 1_000_000     # or at runs this long (reached only for q within ~1e-5 of 0 or 1)
VDR_FORMULA = "delta * (q / (1 - q) - (1 - q) / q)"


def stationary_drift(q, params: dict, rule: rules.Rule | str = "vdr") -> np.ndarray:
    """Expected change of P per trip under ``rule`` without bounds, for independent trips that
    succeed with probability q, in the stationary regime (module docstring); for the VDR,
    delta (q / (1 - q) - (1 - q) / q).

    Args:
        q: (n,) success probabilities; 0 and 1 have no stationary regime and give NaN.
        params: p_initial (the P the steps are taken from), delta.
        rule: a ``forage.rules`` learning rule or its name.

    Returns:
        (n,) expected drift per trip.
    """
    rule = rules.get(rule) if isinstance(rule, str) else rule
    q = np.asarray(q, dtype=float)
    out = np.full(q.shape, np.nan)
    todo = np.flatnonzero((q > 0) & (q < 1))   # robots whose sum has not converged yet
    out[todo] = 0.0
    p0, delta = float(params["p_initial"]), params["delta"]
    start = 1
    while len(todo) and start <= MAX_RUN:
        m = np.arange(start, start + RUN_BLOCK)
        zero = np.zeros_like(m)
        # The counters before the trip: a run of m successes, or (second half) of m failures.
        n_succ, n_fail = np.concatenate([m, zero]), np.concatenate([zero, m])
        p = np.full(2 * RUN_BLOCK, p0)
        gain = rule(p, n_succ, n_fail, np.ones(2 * RUN_BLOCK, bool), -np.inf, np.inf, delta)[0] - p0
        loss = rule(p, n_succ, n_fail, np.zeros(2 * RUN_BLOCK, bool), -np.inf, np.inf, delta)[0] - p0
        done = []
        for i in range(0, len(todo), CHUNK):
            idx = todo[i:i + CHUNK]
            c = q[idx, None]
            w = np.concatenate([(1 - c) * c ** m, c * (1 - c) ** m], axis=1)
            out[idx] += (w * (c * gain + (1 - c) * loss)).sum(axis=1)
            done.append(w[:, [RUN_BLOCK - 1, -1]].max(axis=1) * m[-1] < RUN_WEIGHT_TOL)
        todo = todo[~np.concatenate(done)]
        start += RUN_BLOCK
    return out


def bounded_drift(q, trips, params: dict, rng: np.random.Generator, replicates: int = REPLICATES,
                  rule: rules.Rule | str = "vdr") -> np.ndarray:
    """Mean (P1_end - P1_initial) / trips of the bounded rule under independent trips.

    Each robot makes its own number of trips, each a success with probability q, from
    p_initial with both counters at 0, with ``rule`` and its bounds, as the simulator applies it
    (``rule_replay.replay_final``).

    Args:
        q: (n,) success probabilities.
        trips: (n,) completed trips (>= 1).
        params: p_initial, p_min, p_max, delta.
        rng: source of the simulated outcomes.
        rule: a ``forage.rules`` learning rule or its name.

    Returns:
        (n,) mean drift per trip over ``replicates`` replicates.
    """
    q = np.asarray(q, dtype=float)
    trips = np.asarray(trips, dtype=np.int64)
    values = [params[k] for k in ("p_initial", "p_min", "p_max", "delta")]
    out = np.empty(len(q))
    for i in range(0, len(q), CHUNK):  # bounded memory: replicates x CHUNK x trips outcomes at a time
        qi, ti = q[i:i + CHUNK], trips[i:i + CHUNK]
        outcomes = rng.random((replicates, len(qi), int(ti.max(initial=0)))) < qi[None, :, None]
        final = rule_replay.replay_final(outcomes, ti[None, :], *values, rule)
        out[i:i + CHUNK] = (final - params["p_initial"]).mean(axis=0) / np.maximum(ti, 1)
    return out


def per_robot(exp: Experiment) -> pd.DataFrame:
    """One row per robot: run_id, seed, robot, capability_1/2, deliveries, timeouts, trips, q,
    observed drift, p1_final, at_bound."""
    deliveries, trips = streaks.success_counts(exp, "p1")     # finished trips: deliveries + time-outs
    rb = exp.robots.set_index(["run_id", "robot"])
    out = rb[["seed", "capability_1", "capability_2", "p1_initial", "p1_final", "successes", "failures"]].copy()
    out["deliveries"] = deliveries.astype(int)
    out["timeouts"] = (trips - deliveries).astype(int)
    out["trips"] = out["deliveries"] + out["timeouts"]
    with np.errstate(divide="ignore", invalid="ignore"):
        out["q"] = out["deliveries"] / out["trips"].where(out["trips"] > 0)
        out["observed"] = (out["p1_final"] - out["p1_initial"]) / out["trips"].where(out["trips"] > 0)
    at_min, at_max = rule_replay.at_bounds(out["p1_final"], exp.leave["p_min"], exp.leave["p_max"])
    out["at_bound"] = at_min | at_max
    return out.reset_index()


def _correlations(x: np.ndarray, y: np.ndarray) -> dict:
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return {"n": int(len(x)), "pearson_r": None, "spearman_rho": None, "slope": None, "mean_abs_error": None}
    slope = float(np.polyfit(x, y, 1)[0])
    return {"n": int(len(x)), "pearson_r": float(sps.pearsonr(x, y)[0]), "spearman_rho": float(sps.spearmanr(x, y)[0]),
            "slope": slope, "mean_abs_error": float(np.mean(np.abs(y - x)))}


def summarise(exp: Experiment, rng: np.random.Generator, min_trips: int = MIN_TRIPS) -> tuple[pd.DataFrame, dict]:
    """Per-robot predictions and the numbers that compare them with the observed drift.

    Robots with fewer than ``min_trips`` completed trips are kept in the table but left out of
    the comparisons (their q is too noisy to test a formula with).
    """
    lv, name = exp.leave, exp.leave_rule
    df = per_robot(exp)
    df["predicted"] = stationary_drift(df["q"].to_numpy(), lv, name)
    used = df["trips"] >= min_trips
    df["predicted_bounded"] = np.nan
    df.loc[used, "predicted_bounded"] = bounded_drift(df.loc[used, "q"].to_numpy(), df.loc[used, "trips"].to_numpy(),
                                                      lv, rng, rule=name)
    finite = used & np.isfinite(df["predicted"])
    inner = finite & ~df["at_bound"]
    summary = {
        "experiment": exp.name, "n_runs": exp.n_runs, "n_robots": int(len(df)), "rule": lv, "min_trips": min_trips,
        "learning_rule": name,
        "formula": VDR_FORMULA if rules.get(name) is rules.vdr else f"stationary drift of rule {name}, no bounds",
        "robots_used": int(used.sum()), "robots_few_trips": int((~used).sum()),
        "q_is_0": int((used & (df["q"] == 0)).sum()), "q_is_1": int((used & (df["q"] == 1)).sum()),
        "robots_at_bound": int((used & df["at_bound"]).sum()),
        "events_agree_with_robot_table": bool(((df["deliveries"] == df["successes"]) & (df["timeouts"] == df["failures"])).all()),
        "analytic": _correlations(df.loc[finite, "predicted"].to_numpy(), df.loc[finite, "observed"].to_numpy()),
        "analytic_not_at_bound": _correlations(df.loc[inner, "predicted"].to_numpy(), df.loc[inner, "observed"].to_numpy()),
        "bounded": _correlations(df.loc[used, "predicted_bounded"].to_numpy(), df.loc[used, "observed"].to_numpy()),
        "replicates": REPLICATES,
    }
    return df, summary


def plot(df: pd.DataFrame, summary: dict):
    """Two panels: stationary and bounded prediction against the observed drift, coloured by q."""
    fig, axes = plotting.figure(1, 2, size=(11.0, 4.8), layout="constrained")
    used = df["trips"] >= summary["min_trips"]
    name = summary["learning_rule"]
    vdr = rules.get(name) is rules.vdr
    panels = (("predicted", "analytic", "analytic: delta (q/(1-q) - (1-q)/q)" if vdr else f"stationary {name}, no bounds"),
              ("predicted_bounded", "bounded", f"independent trips, bounded {'VDR' if vdr else name} (simulated)"))
    for ax, (col, key, title) in zip(axes, panels):
        d = df[used & np.isfinite(df[col])]
        sc = ax.scatter(d[col], d["observed"], c=d["q"], cmap="viridis", vmin=0, vmax=1, s=14,
                        edgecolors=np.where(d["at_bound"], "k", "none"), linewidths=0.6)
        lo = float(np.nanmin([d[col].min(), d["observed"].min()])) if len(d) else -1.0
        hi = float(np.nanmax([d[col].max(), d["observed"].max()])) if len(d) else 1.0
        ax.plot([lo, hi], [lo, hi], color="tab:red", lw=1, label="observed = predicted")
        c = summary[key]
        ax.set_title(f"{title}\nn = {c['n']}, Pearson r = {text.number(c['pearson_r'])}, "
                     f"Spearman = {text.number(c['spearman_rho'])}", fontsize=9)
        ax.set_xlabel("predicted drift of P1 per trip")
        ax.legend(loc="upper left", fontsize=8)
    axes[0].set_ylabel("observed drift (p1_final - p1_initial) / trips")
    fig.colorbar(sc, ax=axes, label="q = deliveries / (deliveries + timeouts)", shrink=0.9)
    # q = 0 or 1 has no stationary prediction: those robots are only in the right panel.
    fig.suptitle(f"{summary['experiment']}: drift of P1 per trip under {'the VDR' if vdr else name}, "
                 f"{summary['robots_used']} robots with "
                 f">= {summary['min_trips']} trips (black edge: final P1 at a bound; q = 0: {summary['q_is_0']}, "
                 f"q = 1: {summary['q_is_1']}, not in the left panel)", fontsize=10)
    return fig


def write(df: pd.DataFrame, summary: dict, fig, out) -> tuple[Path, Path]:
    """Save the figure and its numbers side by side: drift_<experiment>.png / .json."""
    out = Path(out)
    png = plotting.save(fig, out / f"drift_{summary['experiment']}.png")
    js = files.write_json(out / f"drift_{summary['experiment']}.json", summary, sort_keys=True)
    return png, js


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.drift", description="Predicted against observed drift of P1.")
    cli.add_store(ap, required=True)
    ap.add_argument("--experiment", default="set1")
    ap.add_argument("--out", type=Path, default=Path("outputs/figures"))
    cli.add_seed(ap, help="seed of the simulated (bounded) prediction")
    ap.add_argument("--min-trips", type=int, default=MIN_TRIPS)
    args = ap.parse_args(argv)
    cli.setup_logging()
    return cli.guarded("pipelines.drift", lambda: draw(args))


def draw(args) -> int:
    """The figure and numbers of ``main``'s arguments."""
    exp = load(args.store, args.experiment)
    df, summary = summarise(exp, np.random.default_rng(args.seed), args.min_trips)
    png, js = write(df, summary, plot(df, summary), args.out)
    log.info("drift: %s, %s (analytic r = %s, bounded r = %s)", png, js,
             text.number(summary["analytic"]["pearson_r"]), text.number(summary["bounded"]["pearson_r"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
