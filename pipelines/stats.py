"""The statistics of the analysis: pure functions on numpy arrays, no pandas, no I/O.

The learning rules are ``forage.rules`` (numpy only), the functions the simulator applies, so a
value replayed here is the simulator's; the simulator itself is never imported.

Every random draw comes from a ``numpy.random.Generator`` passed in by the caller, so a
summary computed twice from the same store is the same, bit for bit. Shapes are given in the
docstrings: R runs, N robots per run, M = R * N robots in all, B Monte-Carlo replicates.

Methods (docs/analysis.md states the same):

- Sarle's bimodality coefficient uses the bias-corrected sample skewness and excess kurtosis;
  BC > 5/9 (the value of a uniform distribution) suggests bimodality.
- Hartigan's dip test uses the ``diptest`` package with its tabulated p-values; on lattice data
  the p-value is the median over seeded jitters (uniform in [-delta/2, +delta/2]).
- Goodness of fit of the forager counts: a parametric-bootstrap (Monte-Carlo) test of the
  Pearson statistic over pooled bins, with the model re-fitted in every replicate, so the
  parameters estimated from the data are accounted for; a classical chi-square on bins pooled
  to expected >= 5 with ``bins - 1 - n_params`` degrees of freedom is reported beside it.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import special
from scipy import stats as sps

from forage import rules

BC_UNIFORM = 5.0 / 9.0
BOUND_TOLERANCE = 1e-12  # a probability this close to p_min or p_max is at the bound
MAX_STREAK = 1000        # needed_streak: longest streak replayed before calling a bound unreachable


# ---------------------------------------------------------------------------------------------
# Bimodality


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


# ---------------------------------------------------------------------------------------------
# Counts against a model: pooling, Pearson, Monte-Carlo goodness of fit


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


def _mc_pvalue(observed: float, replicates: np.ndarray) -> float:
    """Upper-tail Monte-Carlo p-value (1 + #{T* >= T}) / (B + 1)."""
    return float((1 + np.sum(replicates >= observed - 1e-12)) / (len(replicates) + 1))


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
        "p_hat": p_hat, "statistic": t_obs, "gof_pvalue": _mc_pvalue(t_obs, t_sim),
        "dispersion_index": d_obs, "dispersion_pvalue": d_p,
        "chi2_statistic": chi2, "chi2_dof": int(dof), "chi2_bins": int(pools5.shape[1]),
        "chi2_pvalue": float(sps.chi2.sf(chi2, dof)) if dof > 0 else math.nan,
        "expected": exp,
    }


# ---------------------------------------------------------------------------------------------
# Logistic regression and the Poisson-binomial null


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
        "coefficients": beta, "statistic": t_obs, "gof_pvalue": _mc_pvalue(t_obs, t_sim), "expected": exp,
        "capability_lr_statistic": lr, "capability_lr_pvalue": float(sps.chi2.sf(lr, C)),
        "aic_constant": 2 * 1 - 2 * ll_const, "aic_logistic": 2 * (C + 1) - 2 * ll_fit,
    }


# ---------------------------------------------------------------------------------------------
# Agreement of classes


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


def cohen_kappa(table) -> float:
    """Cohen's kappa (p_o - p_e) / (1 - p_e) of a (K, K) confusion table."""
    t = np.asarray(table, float)
    n = t.sum()
    if n == 0:
        return math.nan
    po = np.trace(t) / n
    pe = float(np.sum(t.sum(axis=0) * t.sum(axis=1))) / n**2
    return float((po - pe) / (1 - pe)) if pe < 1 else math.nan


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
    cells = e[None, :] * K + perm_o
    tables = np.stack([np.bincount(c, minlength=K * K) for c in cells]).reshape(n_perm, K, K).astype(float)
    n = len(o)
    po = np.trace(tables, axis1=1, axis2=2) / n
    pe = np.einsum("bi,bi->b", tables.sum(axis=1), tables.sum(axis=2)) / n**2
    ks = (po - pe) / (1 - pe)
    return _mc_pvalue(k_obs, ks)


def spearman(x, y) -> dict:
    """Spearman rank correlation with its two-sided p-value (ties get average ranks)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return {"rho": math.nan, "pvalue": math.nan, "n": int(len(x))}
    r = sps.spearmanr(x, y)
    return {"rho": float(r.statistic), "pvalue": float(r.pvalue), "n": int(len(x))}


# ---------------------------------------------------------------------------------------------
# Streaks and the learning rules (the rules themselves are forage.rules, shared with the simulator)


def at_bounds(x, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """(at p_min, at p_max) masks of ``x`` (n,): within ``BOUND_TOLERANCE`` of the bound, since
    a rule's steps add up in floating point and P can stop a few ulps short of a bound that the
    arithmetic of delta says it reached."""
    x = np.asarray(x, dtype=float)
    return x <= lo + BOUND_TOLERANCE, x >= hi - BOUND_TOLERANCE


def longest_streaks(outcomes) -> tuple[int, int]:
    """(longest run of True, longest run of False) in a sequence of booleans."""
    best = {True: 0, False: 0}
    cur, last = 0, None
    for v in outcomes:
        v = bool(v)
        cur = cur + 1 if v == last else 1
        last = v
        best[v] = max(best[v], cur)
    return best[True], best[False]


def longest_streaks_by_group(success, group, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """``longest_streaks`` of every group at once.

    Args:
        success: (m,) booleans, each group's outcomes contiguous and in order.
        group: (m,) group index in [0, n_groups), non-decreasing.
    Returns:
        (longest run of True, longest run of False), each (n_groups,) int64; 0 for an empty group.
    """
    success, group = np.asarray(success, bool), np.asarray(group, np.int64)
    up, down = np.zeros(n_groups, np.int64), np.zeros(n_groups, np.int64)
    if len(success) == 0:
        return up, down
    new = np.ones(len(success), bool)
    new[1:] = (success[1:] != success[:-1]) | (group[1:] != group[:-1])
    first = np.flatnonzero(new)
    length = np.diff(np.append(first, len(success)))
    value, owner = success[first], group[first]
    np.maximum.at(up, owner[value], length[value])
    np.maximum.at(down, owner[~value], length[~value])
    return up, down


def replay_final(outcomes, lengths, p_initial: float, p_min: float, p_max: float, delta: float,
                 rule: rules.Rule | str = "vdr") -> np.ndarray:
    """P after each of many outcome sequences, every sequence replayed through ``rule`` at once.

    Outcome k of every sequence that has one is passed to the rule in one call; a sequence that
    has ended is not passed. Each value is the simulator's, bit for bit (``forage.rules.replay``
    of that one sequence: the same rule, the same float operations).

    Args:
        outcomes: (..., T) bool, True = success.
        lengths: outcomes per sequence, broadcast against (...); outcome k counts only if
            k < length (<= T).
        p_initial, p_min, p_max, delta: the rule's parameters.
        rule: a ``forage.rules`` learning rule, or its name for ``forage.rules.get``.

    Returns:
        (...) final P; p_initial for an empty sequence.
    """
    rule = rules.get(rule) if isinstance(rule, str) else rule
    outcomes = np.asarray(outcomes, dtype=bool)
    shape, T = outcomes.shape[:-1], outcomes.shape[-1]
    lengths = np.broadcast_to(np.asarray(lengths, dtype=np.int64), shape).ravel()
    # Longest sequences first, so the sequences with a k-th outcome are a leading slice.
    order = np.argsort(-lengths, kind="stable")
    ok = outcomes.reshape(len(lengths), T)[order]
    remaining = -lengths[order]
    n = ok.shape[0]
    p = np.full(n, np.float64(p_initial))
    n_succ, n_fail = np.zeros(n, np.int64), np.zeros(n, np.int64)
    for k in range(min(T, int(lengths.max(initial=0)))):
        m = int(np.searchsorted(remaining, -k, side="left"))  # sequences with length > k
        p[:m], n_succ[:m], n_fail[:m] = rule(p[:m], n_succ[:m], n_fail[:m], ok[:m, k], p_min, p_max, delta)
    out = np.empty(n)
    out[order] = p
    return out.reshape(shape)


def needed_streak(rule: rules.Rule | str, p_initial: float, p_min: float, p_max: float, delta: float,
                  success: bool, longest: int = MAX_STREAK) -> int:
    """Consecutive successes (``success``) or failures that take P from p_initial to p_max
    (p_min) under ``rule``: 0 if already there, -1 if never (within ``longest`` outcomes).

    The VDR's is the closed form ``forage.rules.streak_to_bound``: k successes add
    delta k (k + 1) / 2. Any other rule is replayed (``forage.rules.replay``) until P is within
    ``BOUND_TOLERANCE`` of the bound.
    """
    rule = rules.get(rule) if isinstance(rule, str) else rule
    distance = p_max - p_initial if success else p_initial - p_min
    if rule is rules.vdr:
        return rules.streak_to_bound(distance, delta)
    if distance <= BOUND_TOLERANCE:
        return 0
    path = np.array(rules.replay([success] * longest, p_initial, p_min, p_max, delta, rule))
    low, high = at_bounds(path, p_min, p_max)
    reached = np.flatnonzero(high if success else low)
    return int(reached[0]) + 1 if reached.size else -1


# ---------------------------------------------------------------------------------------------
# Sturdier statistics: the range guard, run-level bootstrap, Holm, the independent-robots null

MIN_SPAN = 0.5  # two peaks need values spanning at least half of the rule's range p_max - p_min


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


def kappa_of_tables(tables) -> np.ndarray:
    """Cohen's kappa of each (K, K) table in (..., K, K); NaN where undefined."""
    t = np.asarray(tables, dtype=float)
    n = t.sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        po = np.trace(t, axis1=-2, axis2=-1) / n
        pe = np.einsum("...i,...i->...", t.sum(axis=-2), t.sum(axis=-1)) / n**2
        k = (po - pe) / (1 - pe)
    return np.where((n > 0) & (pe < 1), k, np.nan)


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


def independent_finals(q, n_outcomes, params: dict, rng: np.random.Generator, replicates: int,
                       rule: rules.Rule | str = "vdr") -> np.ndarray:
    """Final values of robots whose outcomes are independent Bernoulli(q) draws, replayed by ``rule``.

    Each robot keeps its own success probability q and its own number of outcomes, starts at
    p_initial with both counters at 0, and is updated by the rule with its bounds, as the
    simulator applies it (``replay_final``, the bounded simulation of ``pipelines.drift``).

    Args:
        q: (M,) success probabilities; n_outcomes: (M,) outcomes per robot (0: stays at p_initial).
        params: p_initial, p_min, p_max, delta.

    Returns:
        (replicates, M) final values.
    """
    q = np.asarray(q, dtype=float)
    n = np.asarray(n_outcomes, dtype=np.int64)
    outcomes = rng.random((replicates, len(q), int(n.max(initial=0)))) < q[None, :, None]
    values = [params[k] for k in ("p_initial", "p_min", "p_max", "delta")]
    return replay_final(outcomes, n[None, :], *values, rule)


def empirical_pvalue(observed: float, null) -> float:
    """Upper-tail (1 + #{null >= observed}) / (B + 1); NaN when the observed value is undefined."""
    if observed is None or not math.isfinite(observed):
        return math.nan
    null = np.asarray(null, dtype=float)
    null = null[np.isfinite(null)]
    return _mc_pvalue(observed, null)


# ---------------------------------------------------------------------------------------------
# Streak arithmetic


def _run_probability_path(q: np.ndarray, k: int, n_max: int) -> np.ndarray:
    """(n_max + 1, Q) P(a run of >= k successes within t trials), t = 0..n_max, for q (Q,), k >= 1.

    The Markov chain on the current run length (states 0..k-1, absorbed at k) is carried by the
    mass that enters state 0: after trial t the chain is in state j (j <= t) with probability
    u_{t-j} q^j, where u_t is the probability of a failure at trial t with no run of k yet
    (u_0 = 1 for the start). So the mass absorbed at trial t is f_t = q^k u_{t-k}, with
    u_{t-k} = (1 - q) A_{t-k-1} and A the mass not yet absorbed: O(n_max Q) work instead of
    O(n_max k Q). Only non-negative terms are summed into P, so a tiny probability keeps its
    relative precision; rounding errors in A follow the recurrence A_t = A_{t-1} - q^k (1 - q)
    A_{t-k-1}, whose roots are q and the chain's eigenvalues (all in [0, 1] in modulus), so they
    do not grow.
    """
    path = np.zeros((n_max + 1, len(q)))
    if k > n_max:
        return path
    alive = np.ones((n_max + 1, len(q)))
    qk = q**k
    c = qk * (1 - q)
    path[k], alive[k] = qk, 1 - qk  # the first k trials are all successes
    for t in range(k + 1, n_max + 1):
        f = c * alive[t - k - 1]  # no run before t - k, a failure at t - k, then k successes
        path[t] = path[t - 1] + f
        alive[t] = np.maximum(alive[t - 1] - f, 0.0)
    return np.minimum(path, 1.0)


def longest_run_probability(n, q, k: int) -> np.ndarray:
    """P(n independent Bernoulli(q) trials contain a run of at least k consecutive successes).

    Exact, by the dynamic programme over the current run length (a Markov chain with states
    0..k-1 and an absorbing state "a run of k seen"), vectorised over the distinct values of q;
    see ``_run_probability_path``. Work O(max(n) * distinct q), memory (max(n) + 1) * distinct q.
    For failures, pass 1 - q.

    Args:
        n: trials, int >= 0, or an array of them; broadcast against q.
        q: success probability in [0, 1], or an array of them.
        k: run length, int; k <= 0 gives probability 1 (a run of no trials is always there),
            k > n gives 0.

    Returns:
        Array of the broadcast shape of n and q (0-d for scalars): element [i] is the probability
        for n[i] trials at q[i]. The probability after every trial count 0..N at a grid of q is
        ``longest_run_probability(np.arange(N + 1)[:, None], q[None, :], k)``, shape (N + 1, Q).
    """
    n_arr, q_arr = np.asarray(n), np.asarray(q, dtype=float)
    if n_arr.size and (np.any(n_arr < 0) or np.any(n_arr != np.floor(n_arr))):
        raise ValueError(f"n must be integers >= 0, got {n!r}")
    if not np.all((q_arr >= 0) & (q_arr <= 1)):
        raise ValueError(f"q must lie in [0, 1], got {q!r}")
    n_arr, q_arr = np.broadcast_arrays(n_arr.astype(np.int64), q_arr)
    if k <= 0:
        return np.ones(n_arr.shape)
    qs, inv = np.unique(q_arr.ravel(), return_inverse=True)
    path = _run_probability_path(qs, int(k), int(n_arr.max(initial=0)))
    return path[n_arr.ravel(), inv.ravel()].reshape(n_arr.shape)


def trips_needed(q, k: int, level: float = 0.5, n_max: int = 10000) -> np.ndarray:
    """Smallest number of trials n with ``longest_run_probability(n, q, k) >= level``.

    The streak arithmetic: a robot whose trips succeed with probability q needs about this many
    trips for a ``level`` chance of at least one streak of k successes (pass 1 - q for a streak
    of failures). The probability is non-decreasing in n, so this is where it first crosses.

    Args:
        q: (Q,) success probabilities in [0, 1] (any shape; a scalar gives a 0-d array).
        k: streak length (k <= 0: 0 trials needed).
        level: the target probability, in [0, 1]; level 1 is reached only at q = 1 (where n = k)
            or where the probability rounds to 1.
        n_max: the longest number of trials considered.

    Returns:
        float array of q's shape: n, or np.inf where the level is not reached within n_max
        trials (q = 0, or a streak too rare for n_max).
    """
    if not 0 <= level <= 1:
        raise ValueError(f"level must lie in [0, 1], got {level!r}")
    q_arr = np.asarray(q, dtype=float)
    if not np.all((q_arr >= 0) & (q_arr <= 1)):
        raise ValueError(f"q must lie in [0, 1], got {q!r}")
    if k <= 0:
        return np.zeros(q_arr.shape)
    qs, inv = np.unique(q_arr.ravel(), return_inverse=True)
    reached = _run_probability_path(qs, int(k), int(n_max)) >= level
    first = np.where(reached.any(axis=0), np.argmax(reached, axis=0), np.inf)
    return first[inv].reshape(q_arr.shape)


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
