"""Was there time to allocate? Trips, streaks and the streak a bound needs (beyond the paper).

Under the VDR (paper Algorithm 1) k consecutive successes raise P by delta k (k + 1) / 2, so a
robot needs a streak of k_up = min{k : delta k (k + 1) / 2 >= p_max - p_initial} successes to
reach p_max from p_initial, and k_down failures to reach p_min (``forage.rules.streak_to_bound``;
a run with another rule gets its streaks by replaying that rule). A robot's outcomes come from
the event log: for P1, a trip ends in success when it delivers an object (``arrive`` carrying
one) and in failure at a search ``timeout``; for P_obj-k (Algorithm 2), each pick-up attempt of
type k is an outcome (``update: attempt``), or each trip assigned type k (``update: trip``).
If few robots ever string together k_up or k_down outcomes, the final distribution cannot
reach the bounds in the time given, whatever the rule could do in a longer run.

Replaying every robot's outcomes through the run's own rule (``algorithm.leave.rule``,
``algorithm.pickup.rule`` of the stored config; ``vdr`` for stores written before rules were
named), the function the simulator applied, must give its stored final value: the summary
reports the largest difference as a consistency check of the log.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..base import plotting
from ..base.events import delivering
from ..base.load import Experiment
from ..stats import rule_replay, streak_lengths
from .allocation import LABELS, quantities, rule_parameters


def _outcome_rows(exp: Experiment, quantity: str) -> tuple[pd.Series, pd.Series]:
    """(which events are outcomes of ``quantity``, which of them succeed): boolean Series on ``exp.events``."""
    ev = exp.events
    if quantity == "p1":
        return (ev["kind"] == "timeout") | delivering(ev), ev["kind"] == "arrive"
    k = int(quantity[-1])
    if exp.pickup_update == "attempt":
        return ev["kind"].isin(["pickup_success", "pickup_failure"]) & (ev["object_type"] == k), ev["kind"] == "pickup_success"
    return ((ev["kind"] == "timeout") | (ev["kind"] == "arrive")) & (ev["object_type"] == k), ev["kind"] == "arrive"


def outcomes(exp: Experiment, quantity: str, columns=("run_id", "seed", "robot", "seq")) -> pd.DataFrame:
    """One row per outcome that updates ``quantity``: ``columns`` of its event, success."""
    m, ok = _outcome_rows(exp, quantity)
    return exp.events.loc[m, list(columns)].assign(success=ok[m].to_numpy())


def success_counts(exp: Experiment, quantity: str) -> tuple[np.ndarray, np.ndarray]:
    """(successes, outcomes) of every robot, each (M,) in the order of ``exp.robots``: for P1 a
    robot's deliveries and its finished trips (deliveries + search time-outs), whose ratio is its
    trip success q."""
    g = outcomes(exp, quantity, ("run_id", "robot")).groupby(["run_id", "robot"], sort=False)["success"].agg(["sum", "size"])
    g = g.reindex(list(zip(exp.robots["run_id"], exp.robots["robot"].astype(int))), fill_value=0)
    return g["sum"].to_numpy(float), g["size"].to_numpy(np.int64)


def rule_name(exp: Experiment, quantity: str) -> str:
    """Name (or import path) of the rule that updated ``quantity`` in the stored runs: the config's
    ``algorithm.leave.rule`` for P1, ``algorithm.pickup.rule`` for P_obj-k; ``vdr`` when absent."""
    if quantity == "p1":
        return exp.leave_rule
    return str(exp.config["algorithm"]["pickup"].get("rule", "vdr"))


def per_robot(exp: Experiment, quantity: str) -> pd.DataFrame:
    """One row per robot: outcomes and how many succeeded, longest success and failure streaks,
    replayed final value."""
    r = rule_parameters(exp, quantity)
    oc = outcomes(exp, quantity)
    rb = exp.robots[["run_id", "seed", "robot", "trips", f"{quantity}_final"]].copy()
    # Each robot's outcomes, in log order (``seq``), as one row of a padded (robots, longest) array.
    key = pd.MultiIndex.from_frame(rb[["run_id", "robot"]])
    row = key.get_indexer(pd.MultiIndex.from_frame(oc[["run_id", "robot"]]))
    if (row < 0).any():
        raise ValueError(f"{exp.name}: {int((row < 0).sum())} outcome(s) of robots missing from the robots table")
    order = np.lexsort((oc["seq"].to_numpy(), row))
    row, success = row[order], oc["success"].to_numpy(bool)[order]
    lengths = np.bincount(row, minlength=len(rb)).astype(np.int64)
    pos = np.arange(len(row)) - (np.cumsum(lengths) - lengths)[row]
    padded = np.zeros((len(rb), int(lengths.max(initial=0))), dtype=bool)
    padded[row, pos] = success
    up, down = streak_lengths.longest_streaks_by_group(success, row, len(rb))
    rb["outcomes"] = lengths
    rb["outcome_successes"] = np.bincount(row, weights=success, minlength=len(rb)).astype(np.int64)
    rb["longest_success"] = up
    rb["longest_failure"] = down
    rb["replayed"] = rule_replay.replay_final(padded, lengths, r["p_initial"], r["p_min"], r["p_max"], r["delta"],
                                        rule_name(exp, quantity))
    return rb


def summarise(exp: Experiment) -> dict:
    """Per learned probability: streaks needed, streaks seen, fraction at the bounds."""
    out = {}
    for q in quantities(exp):
        r, name = rule_parameters(exp, q), rule_name(exp, q)
        t = per_robot(exp, q)
        up, down = (rule_replay.needed_streak(name, r["p_initial"], r["p_min"], r["p_max"], r["delta"], success)
                    for success in (True, False))
        final = t[f"{q}_final"]
        at_min, at_max = rule_replay.at_bounds(final, r["p_min"], r["p_max"])
        out[q] = {
            "rule": name,
            "needed_success_streak": up, "needed_failure_streak": down,
            "outcomes_per_robot": {"mean": float(t["outcomes"].mean()), "median": float(t["outcomes"].median()),
                                   "max": int(t["outcomes"].max())},
            "trips_per_robot": {"mean": float(t["trips"].mean()), "median": float(t["trips"].median()),
                                "max": int(t["trips"].max())},
            "longest_success": {"median": float(t["longest_success"].median()), "max": int(t["longest_success"].max())},
            "longest_failure": {"median": float(t["longest_failure"].median()), "max": int(t["longest_failure"].max())},
            "fraction_success_streak_reaching_max": fraction_reaching(t["longest_success"], up),
            "fraction_failure_streak_reaching_min": fraction_reaching(t["longest_failure"], down),
            "fraction_at_max": float(at_max.mean()),
            "fraction_at_min": float(at_min.mean()),
            "replay_max_abs_error": float((t["replayed"] - final).abs().max()),
        }
    return out


def fraction_reaching(longest: pd.Series, needed: int) -> float:
    """Fraction of robots whose longest streak is at least ``needed`` (none if the bound is never reached)."""
    return float((longest >= needed).mean()) if needed >= 0 else 0.0


def plot(exp: Experiment, summary: dict, caption: str):
    """Per learned probability: longest streaks against outcomes per robot, with the needed streaks."""
    qs = quantities(exp)
    fig, axes = plotting.figure(1, len(qs), size=(5.2 * len(qs), 4.2), squeeze=False)
    jitter = np.random.default_rng(0)  # display only: spreads coincident integer points
    for ax, q in zip(axes[0], qs):
        t = per_robot(exp, q)
        s = summary[q]
        x = t["outcomes"].to_numpy(float)
        for col, colour, need, name, bound in (
                ("longest_success", "tab:green", s["needed_success_streak"], "success", "max"),
                ("longest_failure", "tab:red", s["needed_failure_streak"], "failure", "min")):
            ax.scatter(x + jitter.uniform(-0.2, 0.2, len(x)), t[col] + jitter.uniform(-0.2, 0.2, len(x)), s=8,
                       color=colour, alpha=0.5, label=f"longest {name} streak")
            plural = "successes" if name == "success" else "failures"
            ax.axhline(need, color=colour, ls="--", lw=1.2, label=f"{plural} needed to reach p_{bound}: {need}")
        hi = max(x.max(), s["needed_success_streak"], s["needed_failure_streak"]) + 1
        ax.plot([0, hi], [0, hi], color="grey", lw=0.8, ls=":")
        ax.set_xlim(-0.5, hi)
        ax.set_ylim(-0.5, hi)
        ax.set_xlabel(f"outcomes per robot that update {LABELS[q]}")
        ax.set_ylabel("streak length")
        ax.set_title(f"{LABELS[q]}: reaching max {100 * s['fraction_success_streak_reaching_max']:.0f} %, "
                     f"min {100 * s['fraction_failure_streak_reaching_min']:.0f} %", fontsize=10)
        ax.legend(loc="upper left", fontsize=7.5)
    fig.suptitle(f"{caption} ({exp.name})", fontsize=11)
    return fig
