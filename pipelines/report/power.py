"""Power beside every verdict: the smallest effect each claim's test detects at the runs it has.

For every claim of the report, data are simulated like the store's at the experiment's R runs of N
robots and judged by the claim's own verdict rule (``verdicts``), ``SIMULATIONS`` data sets per
effect size, with common random numbers across effect sizes so the estimated power rises with
the effect; the effect at which ``POWER`` of them are ``reproduced`` is found by bisection
(``STEPS`` halvings). Each claim's record:

- two peaks: robots at p_min with probability h, at p_max with probability h, the others drawn
  from the store's final values strictly between the bounds (on the rule's lattice); the dip p is
  the median of ``allocation.N_JITTER`` jitters, as in the report. ``detectable``: the smallest h
  (share of the robots at each bound) reproduced with 80 % probability, beside the shares observed.
- binomial: counts Binomial(N, p_hat) (D = 1) judged by the equivalence test at the margin:
  ``power`` is the margin's power (the probability that binomial counts are shown equivalent), and
  ``detectable`` the smallest over-dispersion D the test refutes with 80 % probability
  (chi-square approximation, ``stats.equivalence``).
- preferences: each robot follows the class its capabilities predict with probability w, else
  keeps a class drawn from its run's observed classes (a shuffle within the run); kappa's
  permutation p from ``N_PERM`` permutations (the verdict needs it only where every recall
  passes). ``detectable``: the smallest w reproduced with 80 % probability.

``runs_needed`` is given where a verdict is ``inconclusive`` because of a p-value: for two peaks
(the dip p, BC above 5/9), the fewest runs among ``RUN_STEPS``, resampling the store's runs, at
which 80 % of the verdicts are conclusive; for the binomial claim, by the chi-square approximation
at the observed D (``equivalence.runs_needed``). Elsewhere it is null and ``runs_needed_note`` says why.
"""
from __future__ import annotations

import math

import numpy as np

from ..analyses import allocation, classify
from ..base.load import Experiment
from ..stats import agreement, bimodality, equivalence, rule_replay
from . import verdicts

POWER = 0.8
SIMULATIONS = 40
STEPS = 5
N_PERM = 200
RUN_STEPS = (40, 80, 160, 320)
BINOMIAL_SIMULATIONS = 200
BINOMIAL_BOOT = 500   # replicates per margin of each simulated data set's equivalence test


def _bisect(power_at, lo: float, hi: float, steps: int = STEPS):
    """The smallest effect in [lo, hi] whose power reaches POWER (to (hi - lo) / 2^steps); None if hi does not."""
    if power_at(hi) < POWER:
        return None
    for _ in range(steps):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if power_at(mid) >= POWER else (mid, hi)
    return hi


def _two_peaks_verdicts(x: np.ndarray, r: dict, noise: np.ndarray) -> list[str]:
    """The two-peaks verdict of each simulated data set x (K, R, N) by the report's rule."""
    K = x.shape[0]
    span = (x.max(axis=-1) - x.min(axis=-1)).mean(axis=-1) / (r["p_max"] - r["p_min"])
    flat = x.reshape(K, -1)
    bc, p = bimodality.bimodality_coefficients(flat), bimodality.jittered_dip_pvalues(flat, noise)
    return [verdicts.rejudge("two_peaks", {"span": span[k], "bimodality_coefficient": bc[k]}, p[k]) for k in range(K)]


def two_peaks(exp: Experiment, quantity: str, summary: dict, verdict: str, rng: np.random.Generator) -> dict:
    """Power of a two-peaks claim (the module docstring) from the experiment's final values."""
    r = allocation.rule_parameters(exp, quantity)
    R, N = exp.n_runs, exp.n_robots
    x = exp.robots[f"{quantity}_final"].to_numpy(float)
    lo, hi = rule_replay.at_bounds(x, r["p_min"], r["p_max"])
    inner = x[~(lo | hi)]
    inner = inner if len(inner) else np.array([r["p_initial"]])
    u = rng.random((SIMULATIONS, R, N))
    pick = inner[rng.integers(len(inner), size=(SIMULATIONS, R, N))]
    noise = rng.uniform(-r["delta"] / 2, r["delta"] / 2, size=(SIMULATIONS, allocation.N_JITTER, R * N))

    def power_at(h):
        sim = np.where(u < h, r["p_min"], np.where(u >= 1 - h, r["p_max"], pick))
        return np.mean([v == "reproduced" for v in _two_peaks_verdicts(sim, r, noise)])

    out = {"effect": "share of the robots at each bound (h at p_min and h at p_max)", "target_power": POWER,
           "runs": R, "simulations": SIMULATIONS, "detectable": _bisect(power_at, 0.0, 0.5),
           "observed": {"at_min": summary["at_min"] / summary["n"], "at_max": summary["at_max"] / summary["n"]},
           "runs_needed": None, "runs_needed_note": _two_peaks_note(summary, verdict)}
    if out["runs_needed_note"] is None:
        out["runs_needed"], out["runs_needed_note"] = _two_peaks_runs(exp, quantity, r, rng)
    return out


def _two_peaks_note(s: dict, verdict: str):
    if verdict != "inconclusive":
        return f"the verdict is {verdict}"
    bc_says = s["bimodality_coefficient"] is not None and s["bimodality_coefficient"] > bimodality.BC_UNIFORM
    return None if bc_says else "inconclusive because BC <= 5/9 (a shape, not a p-value: more runs do not move it)"


def _two_peaks_runs(exp: Experiment, quantity: str, r: dict, rng: np.random.Generator, sims: int = 30):
    """The fewest runs of RUN_STEPS at which 80 % of data sets of resampled runs get a conclusive verdict."""
    x = exp.robots[f"{quantity}_final"].to_numpy(float).reshape(exp.n_runs, exp.n_robots)
    for runs in RUN_STEPS:
        sim = x[rng.integers(exp.n_runs, size=(sims, runs))]
        noise = rng.uniform(-r["delta"] / 2, r["delta"] / 2, size=(sims, allocation.N_JITTER, runs * exp.n_robots))
        if np.mean([v != "inconclusive" for v in _two_peaks_verdicts(sim, r, noise)]) >= POWER:
            return runs, f"runs resampled from the store's, {sims} data sets per step of {RUN_STEPS}"
    return None, f"more than {RUN_STEPS[-1]} runs (runs resampled from the store's)"


def binomial(counts, n: int, eq: dict, verdict: str, rng: np.random.Generator) -> dict:
    """Power of a binomial claim: the margin's power by simulation, the refuted D and the runs needed by chi-square."""
    k = np.asarray(counts, int)
    R, m = len(k), equivalence.MARGIN
    p = k.mean() / n
    out = {"effect": "dispersion index D (over-dispersion refuted; D = 1 shown equivalent)", "target_power": POWER,
           "runs": R, "simulations": BINOMIAL_SIMULATIONS, "margin": m, "power": None, "detectable": None,
           "observed": eq.get("dispersion"), "runs_needed": None, "runs_needed_note": f"the verdict is {verdict}"}
    if 0 < p < 1:
        sims = rng.binomial(n, p, size=(BINOMIAL_SIMULATIONS, R))
        judged = [verdicts.rejudge("binomial", {"equivalence": e}, e["pvalue_equivalence"])
                  for e in equivalence.equivalence(sims, n, m, rng, n_boot=BINOMIAL_BOOT, points=0)]
        out["power"] = float(np.mean([v == "reproduced" for v in judged]))
        lo, hi = math.log(m), math.log(n)
        if equivalence.chi2_probabilities(n, R, m, verdicts.ALPHA)[1] >= POWER:
            for _ in range(40):
                mid = (lo + hi) / 2
                lo, hi = (lo, mid) if equivalence.chi2_probabilities(math.exp(mid), R, m, verdicts.ALPHA)[1] >= POWER else (mid, hi)
            out["detectable"] = float(math.exp(hi))
    if verdict == "inconclusive" and eq.get("decision") == "undecided":
        out["runs_needed"] = equivalence.runs_needed(eq["dispersion"], m)
        out["runs_needed_note"] = ("chi-square approximation at the observed D" if out["runs_needed"] is not None
                                   else "D lies on a margin: no number of runs decides it")
    elif verdict == "inconclusive":
        out["runs_needed_note"] = "D is undefined (every run has 0 or N foragers)"
    return out


def preferences(exp: Experiment, verdict: str, rng: np.random.Generator) -> dict:
    """Power of the preference claim (the module docstring)."""
    rb = exp.robots
    classes = list(classify.CLASSES)
    idx = {c: i for i, c in enumerate(classes)}
    e = np.array([idx[c] for c in classify.expected_preference(rb)])
    o = np.array([idx[c] for c in classify.observed_preference(rb)]).reshape(exp.n_runs, exp.n_robots)
    groups = rb["run_id"].to_numpy()
    u = rng.random((SIMULATIONS, e.size))
    shuffled = np.stack([rng.permuted(o, axis=1).ravel() for _ in range(SIMULATIONS)])
    seeds = rng.integers(2**63, size=SIMULATIONS)

    def judged(obs, seed) -> str:
        table = np.bincount(e * 3 + obs, minlength=9).reshape(3, 3)
        rows = table.sum(axis=1)
        recall = {c: (table[i, i] / rows[i] if rows[i] else math.nan) for i, c in enumerate(classes)}
        kappa = agreement.cohen_kappa(table)
        s = {"recall": recall, "kappa": kappa}
        needs_p = all(v > verdicts.RECALL for v in recall.values()) and kappa > 0
        p = (agreement.kappa_permutation_pvalue(e, obs, groups, range(3), np.random.default_rng(seed), N_PERM)
             if needs_p else math.nan)
        return verdicts.rejudge("preferences", s, p)

    def power_at(w):
        sims = np.where(u < w, e[None, :], shuffled)
        return np.mean([judged(obs, sd) == "reproduced" for obs, sd in zip(sims, seeds)])

    return {"effect": "share w of the robots in the class their capabilities predict (the rest shuffled within runs)",
            "target_power": POWER, "runs": exp.n_runs, "simulations": SIMULATIONS, "permutations": N_PERM,
            "detectable": _bisect(power_at, 0.0, 1.0), "observed": None, "runs_needed": None,
            "runs_needed_note": (f"the verdict is {verdict}" if verdict != "inconclusive"
                                 else "inconclusive because a class has no robots (not a p-value)")}


def of_claim(exp: Experiment, summary: dict, claim: dict, rng: np.random.Generator) -> dict:
    """The power record of one claim of ``verdicts.claims`` (its ``kind`` and ``summary_key``)."""
    kind, key = claim["kind"], claim["summary_key"]
    if kind == "two_peaks":
        return two_peaks(exp, key.removesuffix("_final"), summary[key], claim["verdict"], rng)
    if kind == "binomial":
        f = summary[key]
        return binomial(f["counts"], f["n_robots"], f["equivalence"], claim["verdict"], rng)
    return preferences(exp, claim["verdict"], rng)
