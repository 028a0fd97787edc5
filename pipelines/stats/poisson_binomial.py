"""Forager status against capabilities: a logistic fit and the Poisson-binomial null of the counts."""
from __future__ import annotations

import numpy as np
from scipy import special
from scipy import stats as sps

from .goodness_of_fit import histogram, pearson, pooled_bins
from .pvalues import mc_pvalue


def fit_logistic(X, y, ridge: float = 1e-3, n_iter: int = 50) -> np.ndarray:
    """Newton-Raphson fit of P(y = 1) = sigmoid(X beta), batched over replicates.

    A small L2 penalty on the slopes (not the intercept, column 0) keeps beta finite when
    the classes are separable.

    Args:
        X: (M, P) design with a leading column of ones.
        y: (M,) or (B, M) 0/1 outcomes.

    Returns:
        (P,) or (B, P) coefficients.
    """
    X = np.asarray(X, float)
    Y = np.atleast_2d(np.asarray(y, float))
    B, P = Y.shape[0], X.shape[1]
    pen = np.full(P, ridge)
    pen[0] = 0.0
    beta = np.zeros((B, P))
    for _ in range(n_iter):
        mu = special.expit(beta @ X.T)
        grad = (Y - mu) @ X - pen * beta
        H = np.einsum("bm,mi,mj->bij", mu * (1 - mu), X, X) + np.diag(pen + 1e-12)
        step = np.linalg.solve(H, grad[..., None])[..., 0]
        beta = beta + step
        if np.max(np.abs(step)) < 1e-10:
            break
    return beta[0] if np.ndim(y) == 1 else beta


def log_likelihood(p, y) -> float:
    """Bernoulli log-likelihood of 0/1 outcomes ``y`` (M,) under probabilities ``p`` (M,)."""
    p = np.clip(np.asarray(p, float), 1e-300, 1 - 1e-16)
    y = np.asarray(y, float)
    return float(np.sum(y * np.log(p) + (1 - y) * np.log1p(-p)))


def poisson_binomial_pmf(p) -> np.ndarray:
    """Distribution of the number of successes of independent Bernoulli(p_i) trials.

    Args:
        p: (..., N) success probabilities.

    Returns:
        (..., N + 1) probabilities of 0..N successes.
    """
    p = np.asarray(p, float)
    N = p.shape[-1]
    pmf = np.zeros(p.shape[:-1] + (N + 1,))
    pmf[..., 0] = 1.0
    for j in range(N):
        pj = p[..., j : j + 1]
        shifted = np.concatenate([np.zeros(p.shape[:-1] + (1,)), pmf[..., :-1]], axis=-1)
        pmf = pmf * (1 - pj) + shifted * pj
    return pmf


def poisson_binomial_gof(status, covariates, rng: np.random.Generator, n_boot: int = 2000,
                         mc_min_expected: float = 1.0, ridge: float = 1e-3) -> dict:
    """Per-run counts against a Poisson-binomial null with per-robot p from a logistic fit.

    The fit is pooled over runs: logit P(forager) = b0 + b . covariates. Under the null run r
    has PB(p_r1..p_rN) foragers; the expected histogram is the sum of the runs' PB pmfs. The
    Pearson statistic over pooled bins is compared with ``n_boot`` parametric-bootstrap
    replicates (statuses drawn from the fitted p, the model re-fitted each time).

    Args:
        status: (R, N) 0/1 forager status.
        covariates: (R, N, C) robot covariates (capabilities).

    Returns:
        dict of coefficients, gof_pvalue, statistic, expected (N + 1,), capability_lr_pvalue
        (likelihood ratio of the fit against a constant p, chi-square with C dof), aic_constant,
        aic_logistic.
    """
    y = np.asarray(status, float)
    R, N = y.shape
    C = covariates.shape[-1]
    X = np.concatenate([np.ones((R * N, 1)), np.asarray(covariates, float).reshape(R * N, C)], axis=1)
    beta = fit_logistic(X, y.ravel(), ridge)
    p = special.expit(X @ beta).reshape(R, N)
    exp = poisson_binomial_pmf(p).sum(axis=0)
    counts = y.sum(axis=1).astype(int)
    t_obs = pearson(histogram(counts, N), exp, pooled_bins(exp, mc_min_expected))

    ysim = (rng.random((n_boot, R * N)) < p.ravel()).astype(float)
    bsim = fit_logistic(X, ysim, ridge)
    psim = special.expit(bsim @ X.T).reshape(n_boot, R, N)
    esim = poisson_binomial_pmf(psim).sum(axis=1)
    csim = ysim.reshape(n_boot, R, N).sum(axis=2).astype(int)
    t_sim = np.array([pearson(histogram(csim[b], N), esim[b], pooled_bins(esim[b], mc_min_expected))
                      for b in range(n_boot)])

    ll_fit = log_likelihood(p.ravel(), y.ravel())
    p0 = y.mean()
    ll_const = log_likelihood(np.full(R * N, p0), y.ravel())
    lr = max(0.0, 2 * (ll_fit - ll_const))
    return {
        "coefficients": beta, "statistic": t_obs, "gof_pvalue": mc_pvalue(t_obs, t_sim), "expected": exp,
        "capability_lr_statistic": lr, "capability_lr_pvalue": float(sps.chi2.sf(lr, C)),
        "aic_constant": 2 * 1 - 2 * ll_const, "aic_logistic": 2 * (C + 1) - 2 * ll_fit,
    }
