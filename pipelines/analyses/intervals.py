"""How sure are the fractions at the bounds and kappa? Run-level bootstrap confidence intervals.

Robots of one run share an arena and its objects, so they are not independent; runs are. Each
interval resamples whole runs with replacement (``bootstrap.run_bootstrap_ci``, ``N_BOOT``
replicates, percentile interval at ``LEVEL``) and recomputes the statistic on the pooled robots
of the resampled runs:

- the fraction of robots at p_min and at p_max of each learned probability (at a bound: within
  ``rule_replay.BOUND_TOLERANCE``);
- Cohen's kappa of expected against observed preference (modified algorithm), from the sum of
  the resampled runs' confusion tables.
"""
from __future__ import annotations

import numpy as np

from ..base.load import Experiment
from ..stats import agreement, bootstrap, rule_replay
from . import classify
from .allocation import rule_parameters

N_BOOT = 2000
LEVEL = 0.95
METHOD = (f"percentile bootstrap, whole runs resampled with replacement, {N_BOOT} replicates, "
          f"{LEVEL:.0%} interval, statistic recomputed on the pooled robots of the resampled runs")


def _fraction(sums: np.ndarray) -> np.ndarray:
    return sums[..., 0] / sums[..., 1]


def bound_fractions(exp: Experiment, quantity: str, rng: np.random.Generator) -> dict:
    """{"at_min": ci, "at_max": ci}: fraction of robots at each bound of ``quantity``'s rule."""
    r = rule_parameters(exp, quantity)
    rb = exp.robots
    lo, hi = rule_replay.at_bounds(rb[f"{quantity}_final"].to_numpy(float), r["p_min"], r["p_max"])
    runs = rb["run_id"].to_numpy()
    order = {rid: i for i, rid in enumerate(dict.fromkeys(runs))}
    g = np.array([order[x] for x in runs])
    size = np.bincount(g, minlength=len(order))
    return {name: bootstrap.run_bootstrap_ci(np.stack([np.bincount(g, weights=m, minlength=len(order)), size], axis=1),
                                         _fraction, rng, N_BOOT, LEVEL)
            for name, m in (("at_min", lo.astype(float)), ("at_max", hi.astype(float)))}


def kappa(exp: Experiment, rng: np.random.Generator) -> dict:
    """Cohen's kappa of expected against observed preference with its run-level bootstrap CI."""
    rb = exp.robots
    expected = classify.expected_preference(rb).to_numpy()
    observed = classify.observed_preference(rb).to_numpy()
    runs = rb["run_id"].to_numpy()
    tables = np.stack([agreement.confusion_matrix(expected[runs == rid], observed[runs == rid], classify.CLASSES)
                       for rid in dict.fromkeys(runs)])
    return bootstrap.run_bootstrap_ci(tables, agreement.kappa_of_tables, rng, N_BOOT, LEVEL)
