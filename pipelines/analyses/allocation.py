"""Did (sub-)task allocation occur? Distributions of P1, P_obj-1, P_obj-2 at start and end.

Paper Sec. V: "if task allocation occurs ... the distribution of P1 will present two peaks;
otherwise it will have only one peak" (Figures 2, 4, 5, 6). Pooled over all robots of all runs
of an experiment, each final distribution gets Sarle's bimodality coefficient, Hartigan's dip
test (raw, and the median over seeded jitters of width delta, since final values sit on a
lattice of multiples of delta) and the counts at and near each bound.
"""
from __future__ import annotations

import numpy as np

from ..base import plotting, text
from ..base.load import Experiment
from ..stats import bimodality

NEAR_FRACTION = 0.1   # "near" a bound: within 10 % of the rule's range [p_min, p_max]
N_JITTER = 25
MAX_BINS = 40
LABELS = {"p1": "$P_1$", "pobj1": "$P_{obj-1}$", "pobj2": "$P_{obj-2}$"}


def quantities(exp: Experiment) -> list[str]:
    """The learned probabilities of the experiment's algorithm."""
    return ["p1", "pobj1", "pobj2"] if exp.modified else ["p1"]


def rule_parameters(exp: Experiment, quantity: str) -> dict:
    """p_initial, p_min, p_max, delta of the rule that updates ``quantity``."""
    return exp.leave if quantity == "p1" else exp.pickup(int(quantity[-1]))


def summarise(exp: Experiment, quantity: str, rng: np.random.Generator) -> dict:
    """Bimodality statistics of the final values of ``quantity`` ("p1", "pobj1", "pobj2")."""
    r = rule_parameters(exp, quantity)
    x = exp.robots[f"{quantity}_final"].to_numpy(float)
    x0 = exp.robots[f"{quantity}_initial"].to_numpy(float)
    dip, p_raw = bimodality.dip_test(x)
    p_jit, _ = bimodality.jittered_dip_pvalue(x, r["delta"], rng, N_JITTER)
    out = {
        "n": int(len(x)), "mean": float(np.mean(x)), "sd": float(np.std(x, ddof=1)) if len(x) > 1 else float("nan"),
        "min": float(np.min(x)), "max": float(np.max(x)), "median": float(np.median(x)),
        "initial_values": sorted({float(v) for v in x0}),
        "bimodality_coefficient": bimodality.bimodality_coefficient(x),
        "dip": dip, "dip_pvalue": p_jit, "dip_pvalue_raw": p_raw,
        "dip_jitters": N_JITTER, "jitter_width": r["delta"],
        "rule": r,
    }
    out.update(bimodality.bound_counts(x, r["p_min"], r["p_max"], NEAR_FRACTION * (r["p_max"] - r["p_min"])))
    return out


def bin_edges(r: dict, max_bins: int = MAX_BINS) -> np.ndarray:
    """Histogram edges over [p_min, p_max], each bin m lattice steps (m * delta) wide.

    Values move from p_initial in multiples of delta; with edges half-way between lattice
    points every bin holds m lattice values (no aliasing combs), and the bin of p_initial is
    centred on it (within half a step when m is even).
    """
    lo, hi, p0, d = r["p_min"], r["p_max"], r["p_initial"], r["delta"]
    if d <= 0:
        return np.linspace(lo, hi, max_bins + 1)
    m = max(1, int(np.ceil((hi - lo) / (max_bins * d))))
    w, start = m * d, p0 - (m // 2 + 0.5) * d
    j0, j1 = int(np.floor((lo - start) / w)), int(np.ceil((hi - start) / w))
    return start + w * np.arange(j0, j1 + 1)


def plot(exp: Experiment, quantity: str, summary: dict, caption: str):
    """Two panels: frequency of ``quantity`` at the start and at the end, pooled over runs."""
    r = summary["rule"]
    bins = bin_edges(r)
    fig, axes = plotting.figure(1, 2, size=(11, 4))
    label = LABELS[quantity]
    for ax, col, colour, title in ((axes[0], "initial", plotting.START, "start (t = 0 s)"),
                                   (axes[1], "final", plotting.END, f"end (t = {exp.config['timing']['duration']:g} s)")):
        x = exp.robots[f"{quantity}_{col}"].to_numpy(float)
        ax.hist(np.clip(x, r["p_min"], r["p_max"]), bins=bins, color=colour, edgecolor="white")
        ax.axvline(r["p_initial"], color="k", ls="--", lw=0.8, label="initial")
        ax.axvline(r["p_min"], color="k", ls=":", lw=1.0, label="bounds")
        ax.axvline(r["p_max"], color="k", ls=":", lw=1.0)
        pad = 0.02 * (r["p_max"] - r["p_min"])
        ax.set_xlim(r["p_min"] - pad, r["p_max"] + pad)
        ax.set_xlabel(label)
        ax.set_ylabel(f"robots ({exp.n_runs} runs x {exp.n_robots})")
        ax.set_title(f"{label} at the {title}", fontsize=11)
    axes[0].legend(loc="upper right", fontsize=9)
    s = summary
    fig.text(0.5, -0.02, f"end: bimodality coefficient {text.number(s['bimodality_coefficient'])} (5/9 = 0.556); "
             f"dip test p = {text.number(s['dip_pvalue'])} (jittered; raw {text.number(s['dip_pvalue_raw'])}); "
             f"{s['at_min']} at p_min, {s['at_max']} at p_max", ha="center", va="top", fontsize=10)
    fig.suptitle(caption, fontsize=11)
    return fig
