"""P-values from replicates and their multiplicity: Monte-Carlo and empirical p, the two-sample
Mann-Whitney p of the studies' comparisons, Holm's step-down adjustment, and ``ALPHA``, the level
every verdict of the pipelines uses."""
from __future__ import annotations

import math

import numpy as np

ALPHA = 0.05


def mann_whitney(x, y) -> float:
    """Two-sided Mann-Whitney U p of two samples of runs: NaN where one is empty, 1 where they hold
    the same values (scipy gives NaN for two identical constant samples)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if not (len(x) and len(y)):
        return math.nan
    if np.array_equal(np.sort(x), np.sort(y)):
        return 1.0
    from scipy import stats

    return float(stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)


def mc_pvalue(observed: float, replicates: np.ndarray) -> float:
    """Upper-tail Monte-Carlo p-value (1 + #{T* >= T}) / (B + 1)."""
    return float((1 + np.sum(replicates >= observed - 1e-12)) / (len(replicates) + 1))


def empirical_pvalue(observed: float, null) -> float:
    """Upper-tail (1 + #{null >= observed}) / (B + 1); NaN when the observed value is undefined."""
    if observed is None or not math.isfinite(observed):
        return math.nan
    null = np.asarray(null, dtype=float)
    null = null[np.isfinite(null)]
    return mc_pvalue(observed, null)


def holm(pvalues) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error control); NaN entries stay NaN and
    do not count towards the family size.

    Sorted ascending, p_(i) becomes max_{j <= i} min(1, (m - j + 1) p_(j)) (j from 1); rejecting
    where the adjusted p < alpha is Holm's procedure at level alpha.
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = len(ok)
    order = ok[np.argsort(p[ok], kind="stable")]
    adj = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(adj)
    return out
