"""Do preferences follow capabilities? (paper Sec. V-B, Figure 8)

Each robot's observed class (from its final P_obj-1, P_obj-2) is set against the class its
capabilities predict (``classify``): a 3x3 confusion table (rows expected, columns observed),
the accuracy, Cohen's kappa with a permutation p-value (observed labels shuffled within runs)
and the recall of each expected class ("most of the robots that are supposed to be ... are
marked ..."). For both algorithms, the rank correlation between capability and final P1 says
whether the robots that leave the nest more are the more capable ones.
"""
from __future__ import annotations

import numpy as np

from ..base import plotting, text
from ..base.load import Experiment
from ..stats import agreement
from . import classify

N_PERM = 2000


def summarise(exp: Experiment, rng: np.random.Generator) -> dict:
    """Confusion table (expected class -> observed class -> count), accuracy, kappa, recalls."""
    rb = exp.robots
    expected = classify.expected_preference(rb)
    observed = classify.observed_preference(rb)
    table = agreement.confusion_matrix(expected, observed, classify.CLASSES)
    rows = table.sum(axis=1)
    recall = {c: (float(table[i, i] / rows[i]) if rows[i] else float("nan")) for i, c in enumerate(classify.CLASSES)}
    return {
        "classes": list(classify.CLASSES),
        "confusion": {e: {o: int(table[i, j]) for j, o in enumerate(classify.CLASSES)} for i, e in enumerate(classify.CLASSES)},
        "accuracy": agreement.accuracy(table), "kappa": agreement.cohen_kappa(table),
        "kappa_pvalue": agreement.kappa_permutation_pvalue(expected, observed, rb["run_id"].to_numpy(), classify.CLASSES, rng, N_PERM),
        "kappa_permutations": N_PERM,
        "recall": recall, "ties": classify.preference_ties(rb),
        "expected_counts": {c: int(rows[i]) for i, c in enumerate(classify.CLASSES)},
        "observed_counts": {c: int(table[:, i].sum()) for i, c in enumerate(classify.CLASSES)},
        "pobj1_vs_capability_1": agreement.spearman(rb["capability_1"], rb["pobj1_final"]),
        "pobj2_vs_capability_2": agreement.spearman(rb["capability_2"], rb["pobj2_final"]),
    }


def capability_p1(exp: Experiment) -> dict:
    """Spearman correlation of final P1 with each capability, their mean and their maximum."""
    rb = exp.robots
    c = rb[["capability_1", "capability_2"]].to_numpy(float)
    p1 = rb["p1_final"].to_numpy(float)
    return {
        "capability_1": agreement.spearman(c[:, 0], p1), "capability_2": agreement.spearman(c[:, 1], p1),
        "capability_mean": agreement.spearman(c.mean(axis=1), p1), "capability_max": agreement.spearman(c.max(axis=1), p1),
    }


def plot(exp: Experiment, summary: dict, caption: str):
    """Robots at (capability_1, capability_2), coloured by observed class, with the region lines."""
    rb = exp.robots
    observed = classify.observed_preference(rb)
    expected = classify.expected_preference(rb)
    fig, ax = plotting.figure(size=(6.2, 6.2))
    names = {"loafer": "loafer", "type1": "prefers type 1", "type2": "prefers type 2"}
    for c in classify.CLASSES:
        m = (observed == c).to_numpy()
        hit = m & (expected == c).to_numpy()
        ax.scatter(rb["capability_1"][hit], rb["capability_2"][hit], s=22, color=plotting.CLASS_COLOURS[c],
                   edgecolor="k", linewidth=0.3, label=f"{names[c]} ({m.sum()})")
        ax.scatter(rb["capability_1"][m & ~hit], rb["capability_2"][m & ~hit], s=22, color=plotting.CLASS_COLOURS[c],
                   marker="X", edgecolor="k", linewidth=0.3)
    s = classify.CAPABILITY_SPLIT
    # Figure 8's three region lines: x = 0.5 below y = 0.5, y = 0.5 left of x = 0.5, the diagonal.
    ax.plot([s, s], [0, s], color="red", lw=1.5)
    ax.plot([0, s], [s, s], color="red", lw=1.5)
    ax.plot([s, 1], [s, 1], color="red", lw=1.5)
    ax.scatter([], [], marker="X", color="grey", label="class differs from expected")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("capability of picking up type 1")
    ax.set_ylabel("capability of picking up type 2")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    ax.text(1.03, 0.02, f"accuracy {text.number(summary['accuracy'])}\nkappa {text.number(summary['kappa'])} "
            f"(p = {text.number(summary['kappa_pvalue'])})\n{exp.n_runs} runs x {exp.n_robots} robots",
            transform=ax.transAxes, ha="left", va="bottom", fontsize=9)
    ax.set_title(caption, fontsize=11)
    return fig
