"""Agreement of classes and ranks: confusion tables, accuracy, Cohen's kappa (with a permutation
p-value) and Spearman's rank correlation."""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

from .pvalues import mc_pvalue


def confusion_matrix(expected, observed, classes) -> np.ndarray:
    """(K, K) counts: row = expected class, column = observed class, in ``classes`` order."""
    idx = {c: i for i, c in enumerate(classes)}
    m = np.zeros((len(classes), len(classes)), dtype=int)
    for e, o in zip(expected, observed):
        m[idx[e], idx[o]] += 1
    return m


def accuracy(table) -> float:
    t = np.asarray(table, float)
    return float(np.trace(t) / t.sum()) if t.sum() else math.nan


def kappa_of_tables(tables) -> np.ndarray:
    """Cohen's kappa of each (K, K) table in (..., K, K); NaN where undefined."""
    t = np.asarray(tables, dtype=float)
    n = t.sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        po = np.trace(t, axis1=-2, axis2=-1) / n
        pe = np.einsum("...i,...i->...", t.sum(axis=-2), t.sum(axis=-1)) / n**2
        k = (po - pe) / (1 - pe)
    return np.where((n > 0) & (pe < 1), k, np.nan)


def cohen_kappa(table) -> float:
    """Cohen's kappa (p_o - p_e) / (1 - p_e) of a (K, K) confusion table; NaN where undefined."""
    return float(kappa_of_tables(table))


def kappa_permutation_pvalue(expected, observed, groups, classes, rng: np.random.Generator,
                             n_perm: int = 2000) -> float:
    """P(kappa* >= kappa) when observed labels are shuffled within each group (run).

    Args:
        expected, observed: (M,) class labels; groups: (M,) run of each robot (any labels).
    """
    expected, observed = np.asarray(expected), np.asarray(observed)
    groups = np.unique(np.asarray(groups), return_inverse=True)[1].astype(float)
    k_obs = cohen_kappa(confusion_matrix(expected, observed, classes))
    if math.isnan(k_obs):
        return math.nan
    idx = {c: i for i, c in enumerate(classes)}
    e = np.array([idx[c] for c in expected])
    o = np.array([idx[c] for c in observed])
    K = len(classes)
    # Shuffle by sorting random keys within each group.
    keys = rng.random((n_perm, len(o))) + groups[None, :] * 2.0
    order = np.argsort(keys, axis=1, kind="stable")
    base = np.argsort(groups, kind="stable")
    perm_o = np.empty((n_perm, len(o)), dtype=int)
    perm_o[:, base] = o[order]
    cells = e[None, :] * K + perm_o + (K * K) * np.arange(n_perm)[:, None]   # one bincount for every table
    tables = np.bincount(cells.ravel(), minlength=n_perm * K * K).reshape(n_perm, K, K).astype(float)
    return mc_pvalue(k_obs, kappa_of_tables(tables))


def spearman(x, y) -> dict:
    """Spearman rank correlation with its two-sided p-value (ties get average ranks)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return {"rho": math.nan, "pvalue": math.nan, "n": int(len(x))}
    r = sps.spearmanr(x, y)
    return {"rho": float(r.statistic), "pvalue": float(r.pvalue), "n": int(len(x))}
