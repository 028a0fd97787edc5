"""Global sensitivity indices from given data: first-order Sobol indices of a simulated design.

The design is fixed: a space-filling sample of cells (a scrambled Sobol sample over the inputs,
some of them discrete) that has already been simulated, one output value per cell. Estimators
that need designs of their own (Saltelli's radial or pick-freeze matrices, Morris trajectories)
cannot use it, so the indices are estimated from the given (x, y) pairs alone.

Method. The first-order index of input X_i is S_i = Var(E[Y | X_i]) / Var(Y). From data it is
the correlation ratio: the cells are grouped by X_i, one group per level of a discrete input
(at most ``bins`` distinct values), otherwise ``bins`` groups of (nearly) equal counts by rank,
and S is the between-group variance of the group means, weighted by group counts, over the total
variance (both with ddof 0).

Bias correction. Even when Y does not depend on X_i the group means scatter, so S is biased
upwards: under a random permutation of Y its mean is exactly (G - 1) / (n - 1) for G groups of
n cells (0.11 for 8 groups of 64 cells). The permutation null is computed, not assumed: S is
recomputed for ``permutations`` random permutations of Y (the same groups), their mean is the
bias, S_corrected = max(0, (S - null_mean) / (1 - null_mean)) rescales it so that no effect
gives about 0 and a pure effect still gives 1, and the permutation p-value
(1 + #{null >= S}) / (permutations + 1) tests "Y does not depend on X_i" with no distributional
assumption. Binning a continuous input smooths E[Y | X_i] within a bin, which biases S down a
little; more bins trade that for a larger null bias and noisier group means.

Every random draw (the permutations) comes from the ``numpy.random.Generator`` passed in, so a
table computed twice with the same seed is the same, bit for bit. ``first_order`` is numpy
only; ``table`` takes and returns pandas frames.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from . import pvalues

COLUMNS = ["output", "input", "S", "S_corrected", "S_low", "S_high", "null_mean", "p_value", "S_rbd", "S_rbd_low",
           "S_rbd_high", "bins", "n"]
BOOTSTRAP = 500          # Bayesian-bootstrap replicates for the interval of S_corrected
RBD_HARMONICS = 6        # M of RBD-FAST (SALib's default is 10; 6 measured better at n = 64, docs/analysis.md)
RBD_RESAMPLES = 200


def group(x, bins: int) -> np.ndarray:
    """(n,) group of each value of ``x`` (n,), labels 0..G-1.

    At most ``bins`` distinct values: one group per distinct value, in sorted order. Otherwise
    ``bins`` groups of (nearly) equal counts by rank: the value of rank r (0-based) goes to group
    floor(r * bins / n), so counts differ by at most one. Ties are ranked stably (in the order
    they appear in ``x``), so equal values can fall on both sides of a group boundary.
    """
    x = np.asarray(x)
    levels, label = np.unique(x, return_inverse=True)
    if len(levels) <= bins:
        return label.reshape(-1)
    rank = np.empty(len(x), dtype=np.int64)
    rank[np.argsort(x, kind="stable")] = np.arange(len(x))
    return rank * bins // len(x)


def _between_share(y_centred: np.ndarray, member: np.ndarray, counts: np.ndarray, var: float) -> np.ndarray:
    """Correlation ratio of (..., n) centred outcomes for groups ``member`` (n, G) 0/1, counts (G,)."""
    means = (y_centred @ member) / counts
    return (means**2 * counts).sum(axis=-1) / (y_centred.shape[-1] * var)


def first_order(x, y, rng: np.random.Generator, bins: int = 8, permutations: int = 1000) -> dict:
    """First-order Sobol index of the input ``x`` for the output ``y``, from the given pairs.

    Pairs where x or y is missing (NaN, or not finite) are dropped first. The groups are
    ``group(x, bins)``; the null is S over ``permutations`` permutations of y, drawn from ``rng``
    (no draws when the index is undefined). A null value within 1e-12 of S counts as >= S, so
    rounding does not split ties (as in ``stats.pvalues.empirical_pvalue``).

    Args:
        x: (n,) input values of the cells (numbers, or labels of a categorical input).
        y: (n,) output values of the same cells.
        rng: source of the permutations.
        bins: most groups (>= 1).
        permutations: permutations of y for the null (>= 1).

    Returns:
        dict of S (raw correlation ratio), null_mean (mean S under permutations, about
        (bins - 1) / (n - 1)), S_corrected with its 95 % Bayesian-bootstrap interval S_low,
        S_high (``BOOTSTRAP`` replicates drawn from a child of ``rng``), p_value, bins (groups
        used), n (pairs used). S,
        S_corrected, p_value and null_mean are NaN when fewer than 2 groups, y is constant or
        n < 4; S_corrected is NaN too when null_mean is 1 (every cell its own group).
    """
    if bins < 1 or permutations < 1:
        raise ValueError(f"bins and permutations must be >= 1, got {bins!r}, {permutations!r}")
    x, y = np.asarray(x), np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"x and y must be 1-d of one length, got shapes {x.shape} and {y.shape}")
    x_missing = ~np.isfinite(x) if x.dtype.kind in "biuf" else pd.isna(x)
    keep = np.isfinite(y) & ~x_missing
    x, y = x[keep], y[keep]
    n = len(y)
    label = group(x, bins) if n else np.zeros(0, dtype=np.int64)
    G = int(label.max(initial=-1)) + 1
    out = {"S": math.nan, "S_corrected": math.nan, "S_low": math.nan, "S_high": math.nan, "null_mean": math.nan,
           "p_value": math.nan,
           "bins": G, "n": int(n)}
    if G < 2 or n < 4 or np.ptp(y) == 0:
        return out

    member = (label[:, None] == np.arange(G)[None, :]).astype(float)
    counts = member.sum(axis=0)
    yc = y - y.mean()
    var = float(np.mean(yc**2))
    s = float(_between_share(yc, member, counts, var))
    # The bootstrap draws come from a child of ``rng`` (spawning does not advance its stream), so the
    # permutations, and so S_corrected and p_value, are those of before the interval was added.
    boot = rng.spawn(1)[0]
    null = _between_share(rng.permuted(np.broadcast_to(yc, (permutations, n)), axis=1), member, counts, var)
    null_mean = float(null.mean())
    corrected = max(0.0, (s - null_mean) / (1 - null_mean)) if null_mean < 1 else math.nan
    low, high = _bootstrap(member, y, null_mean, boot) if null_mean < 1 else (math.nan, math.nan)
    out.update(S=s, S_corrected=corrected, S_low=low, S_high=high, null_mean=null_mean,
               p_value=pvalues.empirical_pvalue(s, null))
    return out


def _bootstrap(member: np.ndarray, y: np.ndarray, null_mean: float, rng: np.random.Generator,
               n_boot: int = BOOTSTRAP, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of S_corrected by the Bayesian bootstrap (Rubin 1981): each replicate
    weights the cells by Dirichlet(1, ..., 1) weights instead of drawing them with replacement, so
    no cell is duplicated (a duplicated cell always shares its own group, which inflates a
    correlation ratio); the groups and the permutation bias of the whole sample are kept.

    Args:
        member: (n, G) 0/1 group membership; y: (n,) outcomes.
    """
    w = rng.dirichlet(np.ones(len(y)), size=n_boot)                  # (B, n), rows sum to 1
    mean = w @ y                                                      # (B,)
    dev = y[None, :] - mean[:, None]
    total = (w * dev**2).sum(axis=1)
    wg = w @ member                                                   # (B, G) group weights
    with np.errstate(divide="ignore", invalid="ignore"):
        gmean = (w * dev) @ member / wg                               # group means of the deviations
        s = np.nansum(wg * gmean**2, axis=1) / total
    reps = np.maximum(0.0, (s - null_mean) / (1 - null_mean))
    ok = reps[np.isfinite(reps)]
    a = (1 - level) / 2
    return (float(np.quantile(ok, a)), float(np.quantile(ok, 1 - a))) if len(ok) else (math.nan, math.nan)


def rbd_fast(x, y, rng: np.random.Generator, harmonics: int = RBD_HARMONICS,
             resamples: int = RBD_RESAMPLES) -> dict:
    """SALib's RBD-FAST first-order index of ``x`` for ``y`` from the given pairs, with its
    bootstrap 95 % interval (S1 -+ S1_conf): S_rbd, S_rbd_low, S_rbd_high (NaN where undefined).

    RBD-FAST (Tarantola et al. 2006, Tissot & Prieur 2012 bias correction) orders the cells by x
    and reads the first ``harmonics`` Fourier amplitudes of y in that order; like the correlation
    ratio it needs no design of its own.
    """
    from SALib.analyze import rbd_fast as salib_rbd

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    nan = {"S_rbd": math.nan, "S_rbd_low": math.nan, "S_rbd_high": math.nan}
    if len(y) < 2 * harmonics + 2 or np.ptp(y) == 0 or np.ptp(x) == 0:
        return nan
    problem = {"num_vars": 1, "names": ["x"], "bounds": [[float(x.min()), float(x.max())]]}
    r = salib_rbd.analyze(problem, x[:, None], y, M=harmonics, num_resamples=resamples,
                          seed=int(rng.integers(2**31 - 1)))
    s1, conf = float(r["S1"][0]), float(r["S1_conf"][0])
    return {"S_rbd": s1, "S_rbd_low": s1 - conf, "S_rbd_high": s1 + conf}


def table(frame: pd.DataFrame, inputs, outputs, rng: np.random.Generator, bins: int = 8,
          permutations: int = 1000) -> pd.DataFrame:
    """First-order indices of every input for every output: ``first_order`` of each pair.

    Outputs are iterated first, then inputs, each in the order given, all drawing from the one
    ``rng``, so a fixed seed gives fixed numbers.

    Args:
        frame: one row per cell, with the ``inputs`` and ``outputs`` columns.
        inputs, outputs: column names.

    Returns:
        One row per (output, input), columns output, input, S, S_corrected, null_mean, p_value,
        bins, n.
    """
    rows = []
    rbd = rng.spawn(1)[0]        # SALib's seeds: a child stream, so the permutations are unchanged
    for out in outputs:
        y = frame[out].to_numpy(dtype=float, na_value=np.nan)
        for inp in inputs:
            rows.append({"output": out, "input": inp,
                         **first_order(frame[inp].to_numpy(), y, rng, bins, permutations),
                         **rbd_fast(frame[inp].to_numpy(dtype=float), y, rbd)})
    return pd.DataFrame(rows, columns=COLUMNS)
