"""Bimodality of a sample: Sarle's coefficient, Hartigan's dip test (raw and jittered), the
counts at and near a rule's bounds and the range guard (two peaks need values that span the rule).

- Sarle's bimodality coefficient uses the bias-corrected sample skewness and excess kurtosis;
  BC > 5/9 (the value of a uniform distribution) suggests bimodality.
- Hartigan's dip test uses the ``diptest`` package with its tabulated p-values; on lattice data
  the p-value is the median over seeded jitters (uniform in [-delta/2, +delta/2]).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

from .rule_replay import at_bounds

BC_UNIFORM = 5.0 / 9.0
MIN_SPAN = 0.5  # two peaks need values spanning at least half of the rule's range p_max - p_min


def bimodality_coefficient(x) -> float:
    """Sarle's bimodality coefficient (g^2 + 1) / (k + 3 (n-1)^2 / ((n-2)(n-3))).

    g and k are the bias-corrected sample skewness and excess kurtosis.

    Args:
        x: (n,) sample, n >= 4.

    Returns:
        BC in (0, 1]; NaN when n < 4 or the sample is constant (no shape to measure).
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 4 or np.ptp(x) == 0:
        return math.nan
    g = sps.skew(x, bias=False)
    k = sps.kurtosis(x, fisher=True, bias=False)
    return float((g * g + 1) / (k + 3 * (n - 1) ** 2 / ((n - 2) * (n - 3))))


def bimodality_coefficients(x) -> np.ndarray:
    """``bimodality_coefficient`` of every row of ``x`` (K, n) at once (the same formula, for the
    power simulations); NaN for a constant row."""
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    d = x - x.mean(axis=-1, keepdims=True)
    m2, m3, m4 = (np.mean(d ** k, axis=-1) for k in (2, 3, 4))
    with np.errstate(invalid="ignore", divide="ignore"):
        g1, b2 = m3 / m2 ** 1.5, m4 / m2 ** 2 - 3
        g = g1 * math.sqrt(n * (n - 1)) / (n - 2)                                   # scipy's bias=False skewness
        k = ((n + 1) * b2 + 6) * (n - 1) / ((n - 2) * (n - 3))                      # and excess kurtosis
        bc = (g * g + 1) / (k + 3 * (n - 1) ** 2 / ((n - 2) * (n - 3)))
    return np.where(np.ptp(x, axis=-1) > 0, bc, np.nan)


def dip_test(x) -> tuple[float, float]:
    """Hartigan's dip statistic and its tabulated p-value (H0: unimodal).

    Args:
        x: (n,) sample.

    Returns:
        (dip, p_value); a constant sample gives dip 0 and p-value 1.
    """
    import diptest

    x = np.asarray(x, dtype=float)
    if len(x) < 4 or np.ptp(x) == 0:
        return 0.0, 1.0
    dip, p = diptest.diptest(x)
    return float(dip), float(p)


def dip_pvalues(dips, n: int) -> np.ndarray:
    """The tabulated p-values of many dip statistics of samples of one size ``n`` at once: the
    interpolation of ``diptest`` (critical values interpolated on sqrt(n) between the tabulated
    sizes) done once for n, then applied to every dip (``tests/test_stats.py`` checks it equals
    ``diptest.diptest``'s p-value)."""
    from diptest.consts import Consts

    sizes, crit, alpha = Consts._SAMPLE_SIZE, Consts._CRIT_VALS, Consts._ALPHA
    i1 = min(int(sizes.searchsorted(n, side="left")), crit.shape[0] - 1)
    i0 = max(0, i1 - 1)
    n0, n1 = sizes[[i0, i1]]
    y0 = np.sqrt(n0) * crit[i0]
    xp = y0 if i0 == i1 else y0 + float(n - n0) / (n1 - n0) * (np.sqrt(n1) * crit[i1] - y0)
    return 1.0 - np.interp(np.sqrt(n) * np.asarray(dips, float), xp, alpha)


def jittered_dip_pvalues(x, noise) -> np.ndarray:
    """``jittered_dip_pvalue`` of many samples with given jitters: the median over J of the dip
    p-value of x (K, M) + noise (K, J, M), one tabulated interpolation for all (``dip_pvalues``)."""
    import diptest

    y = np.sort(np.asarray(x, float)[:, None, :] + noise, axis=-1)
    dips = np.array([diptest.dipstat(row, sort_x=False) for row in y.reshape(-1, y.shape[-1])])
    return np.median(dip_pvalues(dips, y.shape[-1]).reshape(y.shape[:2]), axis=1)


def jittered_dip_pvalue(x, delta: float, rng: np.random.Generator, n_jitter: int = 25) -> tuple[float, np.ndarray]:
    """Median dip-test p-value over ``n_jitter`` copies of ``x`` plus U(-delta/2, delta/2) noise.

    Values on a lattice of step ``delta`` have ties that the dip test reads as modes; spreading
    each value over its lattice cell removes the ties without moving any value to another cell.

    Args:
        x: (n,) sample.
        delta: lattice step (the rule's delta).
        rng: source of the jitter.

    Returns:
        (median p-value, (n_jitter,) p-values).
    """
    x = np.asarray(x, dtype=float)
    noise = rng.uniform(-delta / 2, delta / 2, size=(n_jitter, len(x)))
    ps = np.array([dip_test(x + e)[1] for e in noise])
    return float(np.median(ps)), ps


def bound_counts(x, lo: float, hi: float, near: float) -> dict:
    """Robots at and near each bound of a rule.

    Args:
        x: (n,) final probabilities.
        lo, hi: the rule's p_min and p_max.
        near: a value within ``near`` of a bound counts as near it.
    """
    x = np.asarray(x, dtype=float)
    at_min, at_max = at_bounds(x, lo, hi)
    near_min, near_max = at_bounds(x, lo + near, hi - near)
    return {
        "at_min": int(np.sum(at_min)), "at_max": int(np.sum(at_max)),
        "near_min": int(np.sum(near_min)), "near_max": int(np.sum(near_max)),
        "near_tolerance": float(near),
    }


def relative_span(x, groups, lo: float, hi: float) -> float:
    """Mean over groups (runs) of max - min of ``x``, relative to the rule's range ``hi - lo``.

    0: nothing moved; 1: every run reaches both bounds.

    Args:
        x: (M,) values; groups: (M,) run of each value (any labels).
    """
    x = np.asarray(x, dtype=float)
    _, g = np.unique(np.asarray(groups), return_inverse=True)
    lo_g = np.full(g.max(initial=-1) + 1, np.inf)
    hi_g = np.full_like(lo_g, -np.inf)
    np.minimum.at(lo_g, g, x)
    np.maximum.at(hi_g, g, x)
    return float(np.mean(hi_g - lo_g) / (hi - lo)) if len(lo_g) else math.nan


def wide_enough(span, min_span: float = MIN_SPAN):
    """The range guard: True where a relative span (``relative_span``) is at least ``min_span``.

    Values that moved only a few lattice steps from p_initial form sparse clusters that the dip
    test reads as modes; they are not a split of the swarm into two groups.
    """
    return np.asarray(span, dtype=float) >= min_span
