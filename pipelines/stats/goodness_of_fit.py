"""Counts against a binomial model: pooled bins, the Pearson statistic and a Monte-Carlo goodness of fit.

The test is a parametric bootstrap of the Pearson statistic over pooled bins, with the model
re-fitted in every replicate, so the parameters estimated from the data are accounted for; a
classical chi-square on bins pooled to expected >= 5 with ``bins - 1 - n_params`` degrees of
freedom is reported beside it.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

from .pvalues import mc_pvalue


def pooled_bins(expected, min_expected: float) -> np.ndarray:
    """Membership matrix of adjacent bins pooled until each pool expects >= ``min_expected``.

    Greedy from the left; a short remainder at the right joins the last pool.

    Args:
        expected: (K,) expected counts per bin.

    Returns:
        (K, G) 0/1 matrix: bin k belongs to pool g.
    """
    e = np.asarray(expected, dtype=float)
    K = len(e)
    pools, start, acc = [], 0, 0.0
    for k in range(K):
        acc += e[k]
        if acc >= min_expected:
            pools.append((start, k + 1))
            start, acc = k + 1, 0.0
    if start < K:
        if pools:
            pools[-1] = (pools[-1][0], K)
        else:
            pools.append((0, K))
    m = np.zeros((K, len(pools)))
    for g, (a, b) in enumerate(pools):
        m[a:b, g] = 1.0
    return m


def pearson(observed, expected, pools) -> float:
    """Pearson chi-square sum (O - E)^2 / E over pooled bins.

    Args:
        observed, expected: (K,) counts per bin; pools: (K, G) from ``pooled_bins``.
    """
    o = np.asarray(observed, float) @ pools
    e = np.asarray(expected, float) @ pools
    keep = e > 0
    return float(np.sum((o[keep] - e[keep]) ** 2 / e[keep]))


def histogram(counts, n: int) -> np.ndarray:
    """(n + 1,) number of runs with 0..n foragers."""
    return np.bincount(np.asarray(counts, dtype=int), minlength=n + 1)[: n + 1].astype(float)


def binomial_pmf(n: int, p: float) -> np.ndarray:
    """(n + 1,) Binomial(n, p) probabilities."""
    return sps.binom.pmf(np.arange(n + 1), n, p)


def dispersion_index(counts, n: int) -> float:
    """Var(counts) / (n p_hat (1 - p_hat)), sample variance with ddof 1; 1 under a binomial.

    Args:
        counts: (R,) successes per run out of ``n``.
    """
    k = np.asarray(counts, float)
    p = k.mean() / n
    denom = n * p * (1 - p)
    if len(k) < 2 or denom == 0:
        return math.nan
    return float(k.var(ddof=1) / denom)


def binomial_gof(counts, n: int, rng: np.random.Generator, n_boot: int = 10000,
                 mc_min_expected: float = 1.0, chi2_min_expected: float = 5.0) -> dict:
    """Goodness of fit of per-run counts to Binomial(n, p_hat), p_hat = mean(counts) / n.

    Monte-Carlo test: the Pearson statistic over bins pooled to expected >= ``mc_min_expected``
    is compared with ``n_boot`` samples of R counts drawn from Binomial(n, p_hat), each with its
    own p_hat and pooling (the parametric bootstrap). The dispersion index gets the same
    treatment (two-sided). A classical chi-square over bins pooled to ``chi2_min_expected``
    with ``G - 2`` degrees of freedom is reported beside it (NaN when G < 3).

    Args:
        counts: (R,) counts per run, each in 0..n.

    Returns:
        dict of p_hat, statistic, gof_pvalue, dispersion_index, dispersion_pvalue, chi2_* keys,
        expected (n + 1,) expected number of runs per count.
    """
    k = np.asarray(counts, dtype=int)
    R = len(k)
    p_hat = float(k.mean() / n)
    exp = R * binomial_pmf(n, p_hat)
    t_obs = pearson(histogram(k, n), exp, pooled_bins(exp, mc_min_expected))
    d_obs = dispersion_index(k, n)

    sims = rng.binomial(n, p_hat, size=(n_boot, R))
    totals = sims.sum(axis=1)
    t_sim = np.empty(n_boot)
    hist = np.zeros((n_boot, n + 1))
    np.add.at(hist, (np.repeat(np.arange(n_boot), R), sims.ravel()), 1.0)
    for tot in np.unique(totals):
        rows = totals == tot
        e = R * binomial_pmf(n, tot / (R * n))
        pools = pooled_bins(e, mc_min_expected)
        o = hist[rows] @ pools
        ee = e @ pools
        keep = ee > 0
        t_sim[rows] = ((o[:, keep] - ee[keep]) ** 2 / ee[keep]).sum(axis=1)
    ps = totals / (R * n)
    with np.errstate(invalid="ignore", divide="ignore"):
        d_sim = sims.var(axis=1, ddof=1) / (n * ps * (1 - ps))
    d_sim = d_sim[np.isfinite(d_sim)]
    if math.isnan(d_obs) or len(d_sim) == 0:
        d_p = math.nan
    else:
        d_p = float(min(1.0, 2 * min((1 + np.sum(d_sim >= d_obs)) / (len(d_sim) + 1),
                                    (1 + np.sum(d_sim <= d_obs)) / (len(d_sim) + 1))))

    pools5 = pooled_bins(exp, chi2_min_expected)
    chi2 = pearson(histogram(k, n), exp, pools5)
    dof = pools5.shape[1] - 2
    return {
        "p_hat": p_hat, "statistic": t_obs, "gof_pvalue": mc_pvalue(t_obs, t_sim),
        "dispersion_index": d_obs, "dispersion_pvalue": d_p,
        "chi2_statistic": chi2, "chi2_dof": int(dof), "chi2_bins": int(pools5.shape[1]),
        "chi2_pvalue": float(sps.chi2.sf(chi2, dof)) if dof > 0 else math.nan,
        "expected": exp,
    }
