"""Is the number of foragers per run binomial? (paper Sec. V-A and V-B, Figures 3 and 7)

A robot is a forager when its final P1 is above its run's midpoint (``classify.foragers``).
The counts per run (ordered by seed) are compared with Binomial(N, p_hat), p_hat the mean
forager fraction, by a Monte-Carlo goodness-of-fit test (``goodness_of_fit.binomial_gof``), and with a
Poisson-binomial null whose per-robot probabilities come from a logistic fit of forager status
on the two capabilities, pooled over runs (``poisson_binomial.poisson_binomial_gof``).

Beside the paper's rule, ``summarise_fixed`` counts the robots whose final P1 is above a fixed
threshold, p_initial (they ended more eager to forage than they started), and applies the same
binomial test. The midpoint rule depends on each run's extremes (one robot far above the rest
moves it), the fixed one does not; the verdict stays with the paper's rule.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..base import plotting, text
from ..base.load import Experiment
from ..stats import equivalence, goodness_of_fit, poisson_binomial
from . import classify

N_BOOT_BINOMIAL = 10000
N_BOOT_PB = 2000
GOF_METHOD = (
    "Monte-Carlo (parametric bootstrap) test of the Pearson chi-square statistic over count bins "
    "pooled left to right to expected >= 1, {n} replicates of R runs drawn from Binomial(N, p_hat) "
    "with p_hat re-estimated in each (this accounts for the degree of freedom lost to p_hat); "
    "p = (1 + #{{T* >= T}}) / (B + 1). Beside it, the asymptotic chi-square on bins pooled to "
    "expected >= 5 with bins - 2 degrees of freedom.")
EQUIVALENCE_METHOD = (
    "equivalence of the dispersion index D = var / (N p_hat (1 - p_hat)) to the binomial's 1 within the margin "
    "[1/m, m], m = {m}: two one-sided Monte-Carlo tests at alpha (TOST) against count models of any D with mean "
    "N p_hat (beta-binomial above 1, Poisson-binomial below), {n} replicates of R runs per D with p_hat re-estimated; "
    "the 90 % interval of D by inverting the one-sided tests over a log grid of D (the margins on it); "
    "smallest_margin = max(high, 1 / low)")
PB_METHOD = (
    "Poisson-binomial null: logit P(forager) = b0 + b1 capability_1 + b2 capability_2 fitted on all "
    "robots of all runs (Newton-Raphson, L2 penalty 1e-3 on the slopes); the expected histogram is the "
    "sum over runs of each run's Poisson-binomial pmf; same Pearson statistic, {n} parametric-bootstrap "
    "replicates with the logistic model re-fitted in each.")


def binomial(exp: Experiment, rng: np.random.Generator) -> tuple[pd.DataFrame, dict]:
    """Forager counts per run (paper's midpoint rule, ordered by seed), their Monte-Carlo binomial
    GoF (``goodness_of_fit.binomial_gof``, ``N_BOOT_BINOMIAL`` replicates) and, drawn after it, the
    equivalence test of their dispersion (``equivalence.equivalence`` at ``equivalence.MARGIN``,
    key ``equivalence``, from a child stream of ``rng``): what the binomial verdict needs."""
    counts = classify.forager_counts(exp.robots)
    k = counts["foragers"].to_numpy(int)
    b = goodness_of_fit.binomial_gof(k, exp.n_robots, rng, N_BOOT_BINOMIAL)
    # a child stream: the GoF and everything drawn after it from ``rng`` keep their numbers
    b["equivalence"] = equivalence.equivalence(k, exp.n_robots, equivalence.MARGIN, rng.spawn(1)[0])[0]
    b["equivalence"]["method"] = EQUIVALENCE_METHOD.format(m=equivalence.MARGIN, n=equivalence.N_BOOT)
    return counts, b


def summarise(exp: Experiment, rng: np.random.Generator, alpha: float) -> dict:
    """Forager counts, the binomial and Poisson-binomial fits, and which of them fits."""
    N = exp.n_robots
    counts, b = binomial(exp, rng)
    k = counts["foragers"].to_numpy(int)
    status = classify.foragers(exp.robots).to_numpy(float).reshape(exp.n_runs, N)
    caps = exp.robots[["capability_1", "capability_2"]].to_numpy(float).reshape(exp.n_runs, N, 2)
    pb = poisson_binomial.poisson_binomial_gof(status, caps, rng, N_BOOT_PB)
    binom_ok, pb_ok = b["gof_pvalue"] >= alpha, pb["gof_pvalue"] >= alpha
    fits = {(True, True): "both", (True, False): "binomial", (False, True): "poisson-binomial",
            (False, False): "neither"}[(binom_ok, pb_ok)]
    return {
        "counts": [int(v) for v in k], "seeds": [int(s) for s in counts["seed"]],
        "n_robots": N, "mean": float(k.mean()), "variance": float(k.var(ddof=1)) if len(k) > 1 else float("nan"),
        "p_hat": b["p_hat"],
        "gof_method": GOF_METHOD.format(n=N_BOOT_BINOMIAL), "gof_statistic": b["statistic"], "gof_pvalue": b["gof_pvalue"],
        "chi2_pooled": {"statistic": b["chi2_statistic"], "dof": b["chi2_dof"], "bins": b["chi2_bins"], "pvalue": b["chi2_pvalue"]},
        "dispersion_index": b["dispersion_index"], "dispersion_pvalue": b["dispersion_pvalue"],
        "equivalence": b["equivalence"],
        "observed": goodness_of_fit.histogram(k, N).astype(int).tolist(),
        "binomial_expected": b["expected"].tolist(),
        "poisson_binomial": {
            "method": PB_METHOD.format(n=N_BOOT_PB), "coefficients": dict(zip(("intercept", "capability_1", "capability_2"),
                                                                            map(float, pb["coefficients"]))),
            "gof_statistic": pb["statistic"], "gof_pvalue": pb["gof_pvalue"], "expected": pb["expected"].tolist(),
            "capability_lr_statistic": pb["capability_lr_statistic"], "capability_lr_pvalue": pb["capability_lr_pvalue"],
            "aic_constant": pb["aic_constant"], "aic_logistic": pb["aic_logistic"],
        },
        "fits": fits,
        "preferred_by_aic": "poisson-binomial" if pb["aic_logistic"] < pb["aic_constant"] else "binomial",
    }


FIXED_METHOD = ("forager: final P1 strictly above p_initial of the P1 rule (a fixed threshold, beside the paper's "
                "midpoint rule); the same Monte-Carlo binomial GoF, {n} replicates")


def summarise_fixed(exp: Experiment, rng: np.random.Generator) -> dict:
    """Forager counts per run (ordered by seed) under the fixed threshold P1 > p_initial, and their
    binomial GoF (``goodness_of_fit.binomial_gof``)."""
    N = exp.n_robots
    rb = exp.robots.assign(forager=exp.robots["p1_final"] > exp.leave["p_initial"])
    per_run = rb.groupby("run_id", sort=False).agg(seed=("seed", "first"), foragers=("forager", "sum")).reset_index()
    k = per_run.sort_values(["seed", "run_id"], kind="stable")["foragers"].to_numpy(int)
    b = goodness_of_fit.binomial_gof(k, N, rng, N_BOOT_BINOMIAL)
    eq = equivalence.equivalence(k, N, equivalence.MARGIN, rng.spawn(1)[0])[0]
    return {
        "equivalence": eq,
        "method": FIXED_METHOD.format(n=N_BOOT_BINOMIAL), "threshold": exp.leave["p_initial"],
        "counts": [int(v) for v in k], "mean": float(k.mean()), "p_hat": b["p_hat"],
        "gof_statistic": b["statistic"], "gof_pvalue": b["gof_pvalue"],
        "dispersion_index": b["dispersion_index"], "dispersion_pvalue": b["dispersion_pvalue"],
        "observed": goodness_of_fit.histogram(k, N).astype(int).tolist(), "binomial_expected": b["expected"].tolist(),
    }


def plot(summary: dict, n_runs: int, caption: str):
    """Observed runs per forager count against the binomial and Poisson-binomial expectations."""
    N = summary["n_robots"]
    k = np.arange(N + 1)
    fig, ax = plotting.figure(size=(7, 4))
    ax.bar(k, summary["observed"], color="tab:blue", alpha=0.7, label=f"observed ({n_runs} runs)")
    ax.plot(k, summary["binomial_expected"], "o-", color="k", label=f"Binomial({N}, {summary['p_hat']:.3f})")
    ax.plot(k, summary["poisson_binomial"]["expected"], "s--", color="tab:red", ms=4,
            label="Poisson-binomial (capability fit)")
    ax.set_xlabel("number of foragers in a run")
    ax.set_ylabel("number of runs")
    ax.set_xticks(k)
    ax.legend(loc="upper left", fontsize=9)
    eq = summary.get("equivalence") or {}
    interval = (f" [{text.number(eq['low'])}, {text.number(eq['high'])}] ({eq['decision']} within 1/{eq['margin']:g}-{eq['margin']:g})"
                if eq.get("decision") not in (None, "undefined") else "")
    ax.text(0.98, 0.97, f"binomial GoF p = {text.number(summary['gof_pvalue'])}\n"
            f"dispersion index D = {text.number(summary['dispersion_index'])}{interval}\n"
            f"Poisson-binomial GoF p = {text.number(summary['poisson_binomial']['gof_pvalue'])}",
            transform=ax.transAxes, ha="right", va="top", fontsize=9, bbox=dict(boxstyle="round", fc="white", alpha=0.85))
    ax.set_title(caption, fontsize=11)
    return fig
