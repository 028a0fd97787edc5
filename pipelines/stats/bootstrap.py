"""Percentile bootstrap intervals over runs (the independent units): of a statistic of pooled
per-run tallies, and of a statistic of two groups' means."""
from __future__ import annotations

import math

import numpy as np


def run_bootstrap_ci(per_run, statistic, rng: np.random.Generator, n_boot: int = 2000,
                     level: float = 0.95) -> dict:
    """Percentile bootstrap CI of a statistic of the sum over runs, runs resampled with replacement.

    Runs are the independent units (robots of one run interact), so whole runs are resampled.

    Args:
        per_run: (R, ...) per-run additive tallies (counts, confusion tables).
        statistic: maps (..., *per_run.shape[1:]) sums to (...) values, vectorised.
        rng: source of the resampled run indices.

    Returns:
        dict of estimate (on all runs), low, high, level, n_boot, n_runs; NaN replicates
        (e.g. an undefined kappa) are left out of the percentiles and counted (``undefined``).
    """
    t = np.asarray(per_run, dtype=float)
    R = t.shape[0]
    idx = rng.integers(0, R, size=(n_boot, R))
    reps = np.asarray(statistic(t[idx].sum(axis=1)), dtype=float)
    ok = reps[np.isfinite(reps)]
    a = (1 - level) / 2
    low, high = (np.quantile(ok, [a, 1 - a]) if len(ok) else (math.nan, math.nan))
    return {"estimate": float(statistic(t.sum(axis=0))), "low": float(low), "high": float(high), "level": level,
            "n_boot": n_boot, "n_runs": int(R), "undefined": int(len(reps) - len(ok))}


def two_sample_bootstrap_ci(x, y, statistic, rng: np.random.Generator, n_boot: int = 2000,
                            level: float = 0.95) -> dict:
    """Percentile bootstrap CI of ``statistic(mean x, mean y)``, the runs of each sample
    resampled with replacement, independently (two independent groups of runs).

    Args:
        x: (R,) per-run values of one group; y: (S,) of the other.
        statistic: maps (mean x, mean y) arrays to values, vectorised (ratio, difference).
    Returns:
        dict of estimate, low, high (NaN when a group is empty, the estimate is not finite, or
        no replicate is; non-finite replicates are left out of the percentiles).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if not len(x) or not len(y):
        return {"estimate": math.nan, "low": math.nan, "high": math.nan}
    mx = x[rng.integers(0, len(x), size=(n_boot, len(x)))].mean(axis=1)
    my = y[rng.integers(0, len(y), size=(n_boot, len(y)))].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        reps = np.asarray(statistic(mx, my), float)
        est = float(statistic(x.mean(), y.mean()))
    est = est if math.isfinite(est) else math.nan      # a ratio over a zero mean is undefined
    ok = reps[np.isfinite(reps)]
    a = (1 - level) / 2
    low, high = (np.quantile(ok, [a, 1 - a]) if len(ok) else (math.nan, math.nan))
    return {"estimate": est, "low": float(low), "high": float(high)}


def mean_ci(x, rng: np.random.Generator, n_boot: int = 2000, level: float = 0.95) -> dict:
    """Percentile bootstrap CI of the mean of per-run values ``x`` (R,), runs resampled with
    replacement. Returns dict of estimate, low, high (NaN for an empty sample)."""
    x = np.asarray(x, float)
    if not len(x):
        return {"estimate": math.nan, "low": math.nan, "high": math.nan}
    reps = x[rng.integers(0, len(x), size=(n_boot, len(x)))].mean(axis=1)
    a = (1 - level) / 2
    low, high = np.quantile(reps, [a, 1 - a])
    return {"estimate": float(x.mean()), "low": float(low), "high": float(high)}
