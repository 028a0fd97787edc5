"""Would independent robots show the same two peaks? A model-based null for bimodality (beyond the paper).

The dip test and Sarle's coefficient ask whether the final values have one peak or two; they
cannot say whether two peaks need more than each robot learning on its own. Here every robot
keeps its observed success rate q (successes / outcomes of the learned probability, from the
event log as ``analyses.streaks.outcomes`` reads it: trips for P1, pick-up attempts or trips
of type k for P_obj-k) and its own number of outcomes, and draws independent Bernoulli(q)
outcomes, replayed by the run's own rule with its bounds (``rule_replay.independent_finals``, the
bounded simulation of ``studies.drift``). Over ``REPLICATES`` seeded replicates of the whole
pooled sample:

- the raw dip statistic and Sarle's BC of each replicate; the observed values' place in them,
  the upper-tail empirical p (1 + #{null >= observed}) / (B + 1);
- the fraction of replicates that pass the paper's two-peaks test (jittered dip p < alpha with
  one jitter per replicate, and BC > 5/9), i.e. how often independent robots alone "reproduce".

The observed bimodality exceeds what independent robots show when both empirical p-values are
below alpha. Robots differ in q (capabilities differ), so independent robots can themselves
have two peaks; a "reproduced" two-peaks verdict with no excess means the split is what
independent learners with those success rates produce, not more. q is in-sample (estimated
from the outcomes it replaces) and constant in time: the assumptions of ``studies.drift``.
"""
from __future__ import annotations

import numpy as np

from ..base.load import Experiment
from ..stats import bimodality, pvalues, rule_replay
from .allocation import rule_parameters
from .streaks import rule_name, success_counts

REPLICATES = 300
METHOD = ("each robot's outcomes redrawn as independent Bernoulli(q), q its observed success rate, with its own number "
          "of outcomes, replayed by the run's rule with its bounds; {n} seeded replicates of the pooled sample; "
          "empirical p = (1 + #{{null >= observed}}) / (B + 1) for the raw dip statistic and for BC; "
          "null_pass_fraction: replicates with one-jitter dip p < alpha and BC > 5/9")


def per_robot(exp: Experiment, quantity: str) -> tuple[np.ndarray, np.ndarray]:
    """(q, n_outcomes), each (M,) in the order of ``exp.robots``; q = 0.5 where there is no outcome
    (unused: a robot with no outcome stays at p_initial)."""
    successes, n = success_counts(exp, quantity)
    q = np.where(n > 0, successes / np.maximum(n, 1), 0.5)
    return q, n


def null_statistics(finals, delta: float, rng: np.random.Generator) -> dict:
    """(B,) raw dip statistic, one-jitter dip p-value and BC of each replicate's (B, M) values."""
    import diptest

    finals = np.asarray(finals, dtype=float)
    jit = finals + rng.uniform(-delta / 2, delta / 2, size=finals.shape)
    dip = np.array([diptest.dipstat(x) if np.ptp(x) > 0 else 0.0 for x in finals])
    p_jit = np.array([bimodality.dip_test(x)[1] for x in jit])
    bc = np.array([bimodality.bimodality_coefficient(x) for x in finals])
    return {"dip": dip, "dip_pvalue": p_jit, "bc": bc}


def compare(observed_dip: float, observed_bc: float, null: dict, alpha: float) -> dict:
    """Where the observed dip statistic and BC fall in the null's replicates."""
    p_dip = pvalues.empirical_pvalue(observed_dip, null["dip"])
    p_bc = pvalues.empirical_pvalue(observed_bc, null["bc"])
    passes = (null["dip_pvalue"] < alpha) & (np.nan_to_num(null["bc"], nan=0.0) > bimodality.BC_UNIFORM)
    q = lambda v: [float(x) for x in np.nanquantile(v, [0.05, 0.5, 0.95])] if np.isfinite(v).any() else [None] * 3
    both = [p < alpha for p in (p_dip, p_bc) if np.isfinite(p)]
    return {
        "dip_empirical_pvalue": p_dip, "bc_empirical_pvalue": p_bc,
        "null_dip_q05_q50_q95": q(null["dip"]), "null_bc_q05_q50_q95": q(null["bc"]),
        "null_pass_fraction": float(np.mean(passes)),
        "exceeds_independent": bool(len(both) == 2 and all(both)),
    }


def summarise(exp: Experiment, quantity: str, observed: dict, rng: np.random.Generator, alpha: float,
              replicates: int = REPLICATES) -> dict:
    """The independent-robots null of ``quantity`` against its observed ``*_final`` summary."""
    r = rule_parameters(exp, quantity)
    q, n = per_robot(exp, quantity)
    finals = rule_replay.independent_finals(q, n, r, rng, replicates, rule_name(exp, quantity))
    null = null_statistics(finals, r["delta"], rng)
    out = compare(observed["dip"], observed["bimodality_coefficient"], null, alpha)
    out.update({"replicates": replicates, "method": METHOD.format(n=replicates),
                "q_mean": float(np.mean(q[n > 0])) if (n > 0).any() else None,
                "q_sd": float(np.std(q[n > 0], ddof=1)) if (n > 0).sum() > 1 else None,
                "robots_without_outcomes": int((n == 0).sum())})
    return out
