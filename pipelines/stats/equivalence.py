"""Equivalence of count dispersion to the binomial's: is D = var / (N p (1 - p)) within [1/m, m]?

"Follows the binomial" is a claim of similarity, so it is shown by an equivalence test, not by a
test that fails to reject. The measure is the dispersion index D of R per-run counts out of N
(1 under Binomial(N, p)). Its sampling distribution is taken from a family of count models with
mean N p and any dispersion D, the binomial at D = 1:

- D > 1, runs differ (``beta-binomial``): each run draws its own p_r ~ Beta with mean p and
  intra-run correlation rho = (D - 1) / (N - 1), so var = N p (1 - p) (1 + (N - 1) rho); D < N.
- D < 1, robots differ (``Poisson-binomial``): robot i succeeds with p_i = (1 - lam) p + lam b_i,
  b the most uneven split of N p over the robots (floor(N p) ones, one robot at the fraction,
  zeros), so var = N p (1 - p) - lam^2 (sum b_i^2 - N p^2); lam in [0, 1] reaches the smallest
  D any Poisson-binomial of mean N p has (``smallest_dispersion``).

For each D on a grid the estimate D* of ``n_boot`` replicates of R runs (p re-estimated in each)
gives the one-sided Monte-Carlo p-values of the observed estimate D_obs: p_low(D) = P_D(D* >= D_obs)
(small: the truth is above D) and p_high(D) = P_D(D* <= D_obs) (small: the truth is below D).
The (1 - 2 alpha) interval of D is every D neither rejects (each curve made monotone, which only
widens it; its ends interpolated in log D). Two one-sided tests at alpha decide:

- ``equivalent`` when p_high(m) < alpha and p_low(1/m) < alpha (the interval lies inside [1/m, m]);
  the TOST p is the larger of the two;
- ``different`` when p_low(m) < alpha or p_high(1/m) < alpha (the interval lies beyond a margin);
- ``undecided`` otherwise. The margins are always on the grid, so the verdict and the interval agree.

``smallest_margin`` = max(high, 1 / low) is the margin at which the counts would be shown equivalent.
``margin_for_power`` is the margin of the chi-square approximation (D* ~ D chi2_{R-1} / (R - 1))
at which the test shows binomial counts (D = 1) equivalent with a given probability; ``runs_needed``
uses the same approximation for the runs a conclusive answer would need.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as sps

from .pvalues import ALPHA

N_BOOT = 2000
GRID_POINTS = 14   # log-spaced points around the chi-square interval, besides the margins and 1
DESIGN_RUNS = 20   # the runs per experiment of the reproduction (seeds 0-19)
POWER = 0.8


def smallest_dispersion(n: int, p) -> np.ndarray:
    """The smallest D of any Poisson-binomial count of mean n p: the fraction f of n p above its
    floor is the only robot left uncertain, f (1 - f) / (n p (1 - p)); 0 when n p is whole."""
    p = np.asarray(p, float)
    f = n * p - np.floor(n * p + 1e-12)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((p > 0) & (p < 1), f * (1 - f) / (n * p * (1 - p)), np.nan)


def dispersion_of(counts, n: int) -> np.ndarray:
    """D of each row of counts (..., R): sample variance (ddof 1) / (n p (1 - p)), p the row mean / n;
    NaN where p is 0 or 1 (every count 0 or every count n: no dispersion to compare)."""
    k = np.asarray(counts, float)
    p = k.mean(axis=-1) / n
    with np.errstate(invalid="ignore", divide="ignore"):
        d = k.var(axis=-1, ddof=1) / (n * p * (1 - p))
    return np.where((p > 0) & (p < 1), d, np.nan)


def draw_counts(n: int, p: float, d: float, shape: tuple, rng: np.random.Generator) -> np.ndarray:
    """Counts of ``shape`` from the family at mean n p and dispersion ``d`` (the module docstring)."""
    if d > 1:
        rho = min((d - 1) / (n - 1), 1 - 1e-9)
        s = 1 / rho - 1
        return rng.binomial(n, rng.beta(p * s, (1 - p) * s, size=shape))
    if d == 1:
        return rng.binomial(n, p, size=shape)
    whole = int(math.floor(n * p + 1e-12))
    f = n * p - whole
    d_min = float(smallest_dispersion(n, p))
    lam = math.sqrt(min(1.0, (1 - d) / (1 - d_min))) if d_min < 1 else 0.0
    base = (1 - lam) * p
    out = rng.binomial(whole, base + lam, size=shape)
    if whole < n:
        out = out + rng.binomial(1, base + lam * f, size=shape) + rng.binomial(n - whole - 1, base, size=shape)
    return out


def grid(d_obs: float, n: int, p: float, runs: int, margin: float, alpha: float, points: int = GRID_POINTS) -> np.ndarray:
    """The D values tested: ``points`` log-spaced around the chi-square interval of ``d_obs``
    (a third of its low end to three times its high end), the margins and 1, inside the family's reach."""
    lo_reach = max(float(smallest_dispersion(n, p)) * 1.001, 1e-3)
    hi_reach = n * (1 - 1e-6)
    fixed = [1 / margin, margin]
    if points and math.isfinite(d_obs):
        fixed.append(1.0)
        lo, hi = chi2_interval(max(d_obs, 1e-3), runs, alpha)
        fixed += list(np.geomspace(max(lo / 3, lo_reach), min(hi * 3, hi_reach), points))
    g = np.unique(np.clip(fixed, lo_reach, hi_reach))
    return g


def _crossing(g: np.ndarray, p: np.ndarray, alpha: float, rising: bool) -> float:
    """Where a monotone p-value curve over ``g`` crosses alpha, interpolated in log D; the grid's
    end when it never does on the side that is not rejected."""
    keep = p >= alpha
    if rising:   # p_low: rejected (p < alpha) at small D; the interval starts where it is kept
        if keep[0] or not keep.any():
            return float(g[0]) if keep[0] else float(g[-1])
        j = int(np.argmax(keep))
        a, b = j - 1, j
    else:        # p_high: kept at small D, rejected beyond the interval's end
        if keep[-1] or not keep.any():
            return float(g[-1]) if keep[-1] else float(g[0])
        j = len(keep) - 1 - int(np.argmax(keep[::-1]))
        a, b = j, j + 1
    la, lb = math.log(g[a]), math.log(g[b])
    pa, pb = p[a], p[b]
    t = 0.5 if pa == pb else (alpha - pa) / (pb - pa)
    return float(math.exp(la + min(max(t, 0.0), 1.0) * (lb - la)))


def equivalence(counts, n: int, margin: float, rng: np.random.Generator, alpha: float = 0.05,
                n_boot: int = N_BOOT, points: int = GRID_POINTS) -> list[dict]:
    """The equivalence test of every row of counts (K, R) (or one row (R,)); rows with the same
    total share their Monte-Carlo replicates (each total is one p, one reference per grid point).

    Args:
        counts: (K, R) or (R,) counts per run, each in 0..n.
        margin: m > 1; equivalence is D in [1/m, m].
        points: grid points besides the margins and 1 (0: the margins only, enough for the decision).

    Returns:
        per row a dict: dispersion (D_obs), p_hat, low, high (the 1 - 2 alpha interval), level,
        smallest_margin, pvalue_equivalence (TOST), pvalue_difference, decision
        ('equivalent', 'different', 'undecided' or 'undefined' when p_hat is 0 or 1), n_boot.
    """
    k = np.atleast_2d(np.asarray(counts, int))
    K, R = k.shape
    d_obs = dispersion_of(k, n)
    totals = k.sum(axis=1)
    out: list[dict] = [{} for _ in range(K)]
    for tot in np.unique(totals):
        rows = np.flatnonzero(totals == tot)
        p = tot / (R * n)
        base = {"p_hat": float(p), "level": 1 - 2 * alpha, "n_boot": n_boot, "margin": margin}
        if not 0 < p < 1:
            for i in rows:
                out[i] = {**base, "dispersion": math.nan, "low": math.nan, "high": math.nan, "smallest_margin": math.nan,
                          "pvalue_equivalence": math.nan, "pvalue_difference": math.nan, "decision": "undefined"}
            continue
        finite = d_obs[rows][np.isfinite(d_obs[rows])]
        centre = float(np.median(finite)) if len(finite) else 1.0
        g = grid(centre if len(rows) == 1 else math.nan, n, p, R, margin, alpha, points if len(rows) == 1 else 0)
        sims = np.stack([dispersion_of(draw_counts(n, p, float(d), (n_boot, R), rng), n) for d in g])   # (G, B)
        ok = np.isfinite(sims)
        b = ok.sum(axis=1)
        for i in rows:
            x = d_obs[i]
            p_low = (1 + np.sum(ok & (sims >= x - 1e-12), axis=1)) / (b + 1)
            p_high = (1 + np.sum(ok & (sims <= x + 1e-12), axis=1)) / (b + 1)
            p_low = np.maximum.accumulate(p_low)                 # rising in D
            p_high = np.maximum.accumulate(p_high[::-1])[::-1]   # falling in D
            at = lambda v: int(np.argmin(np.abs(g - v)))
            lo_m, hi_m = at(1 / margin), at(margin)
            p_eq = float(max(p_high[hi_m], p_low[lo_m]))
            p_diff = float(min(p_low[hi_m], p_high[lo_m]))
            low, high = _crossing(g, p_low, alpha, rising=True), _crossing(g, p_high, alpha, rising=False)
            decision = "equivalent" if p_eq < alpha else "different" if p_diff < alpha else "undecided"
            out[i] = {**base, "dispersion": float(x), "low": low, "high": high,
                      "smallest_margin": float(max(high, 1 / low, 1.0)),
                      "pvalue_equivalence": p_eq, "pvalue_difference": p_diff, "decision": decision}
    return out


def chi2_interval(d: float, runs: int, alpha: float = 0.05) -> tuple[float, float]:
    """The (1 - 2 alpha) interval of D by the chi-square approximation D* ~ D chi2_{R-1} / (R - 1)."""
    f = runs - 1
    return d * f / sps.chi2.ppf(1 - alpha, f), d * f / sps.chi2.ppf(alpha, f)


def chi2_probabilities(d: float, runs, margin: float, alpha: float):
    """(P(equivalent), P(different)) at true dispersion ``d`` and ``runs`` (array), chi-square approximation."""
    f = np.asarray(runs, float) - 1
    q_lo, q_hi = sps.chi2.ppf(alpha, f) / f, sps.chi2.ppf(1 - alpha, f) / f
    # interval [D*/q_hi, D*/q_lo]; D* = d X / f, X ~ chi2_f
    cdf = lambda v: sps.chi2.cdf(np.maximum(v, 0) * f / d, f)
    p_eq = np.clip(cdf(margin * q_lo) - cdf(q_hi / margin), 0, 1)
    p_diff = 1 - cdf(margin * q_hi) + cdf(q_lo / margin)
    return p_eq, p_diff


def margin_for_power(runs: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """The margin m at which binomial counts (D = 1) of ``runs`` runs are shown equivalent with
    probability ``power``, by the chi-square approximation (bisection in log m)."""
    lo, hi = 1.0, 1e3
    for _ in range(100):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if chi2_probabilities(1.0, runs, mid, alpha)[0] >= power else (mid, hi)
    return hi


def runs_needed(d: float, margin: float, alpha: float = 0.05, power: float = 0.8, most: int = 100000):
    """The fewest runs at which, if the true dispersion were ``d``, the test would be conclusive
    (equivalent or different) with probability ``power``, by the chi-square approximation; None
    when ``d`` is undefined or even ``most`` runs do not suffice (d on a margin)."""
    if d is None or not math.isfinite(d) or d <= 0:
        return None
    runs = np.unique(np.geomspace(3, most, 400).astype(int))
    p_eq, p_diff = chi2_probabilities(d, runs, margin, alpha)
    hit = np.flatnonzero(p_eq + p_diff >= power)
    if not len(hit):
        return None
    j = hit[0]
    lo = runs[j - 1] + 1 if j else 3
    for r in range(int(lo), int(runs[j]) + 1):
        e, df = chi2_probabilities(d, [r], margin, alpha)
        if e[0] + df[0] >= power:
            return r
    return int(runs[j])


# "Very similar" (paper Sec. V-A): the margin at which 20 binomial runs are shown equivalent with
# 80 % probability; a property of the design, not of any result (docs/analysis.md).
MARGIN = round(margin_for_power(DESIGN_RUNS, ALPHA, POWER), 2)
