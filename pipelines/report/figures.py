"""Drawing every figure of an experiment from its loaded tables and its summary.

Captions name the paper's figure (Sec. III-B Figure 1, Sec. V Figures 2-8); the figures beyond
the paper say so. ``CAPTIONS`` is shared with the report.
"""
from __future__ import annotations

from pathlib import Path

from ..analyses import allocation, dynamics, environment, foragers, preference, streaks
from ..base import paths, plotting
from ..base.load import Experiment
from .verdicts import LABELS

PAPER_FIGURE = {"environment": 1, ("p1", "set1"): 2, ("foragers", "set1"): 3, ("p1", "set2"): 4, ("pobj1", "set2"): 5,
                ("pobj2", "set2"): 6, ("foragers", "set2"): 7, ("preference", "set2"): 8}
TITLES = {
    "environment": "Experiment environment",
    "p1": "Frequency of P1 observed", "pobj1": "Frequency of P_obj-1 observed", "pobj2": "Frequency of P_obj-2 observed",
    "foragers": "Number of foragers per run vs the theoretical binomial distribution",
    "preference": "Robot preference corresponding to mechanical difference",
    "p1_time": "P1 of every robot over time", "foragers_time": "Number of foragers over time",
    "deliveries": "Deliveries per object type over time", "streaks": "Longest streaks vs the streak needed to reach a bound",
}


def caption(kind: str, experiment: str) -> str:
    """'Paper Fig. n (Set x): title' for the paper's figures, 'Beyond the paper: title' otherwise."""
    label = LABELS.get(experiment, experiment)
    n = PAPER_FIGURE.get(kind if kind == "environment" else (kind, experiment))
    if kind in paths.BEYOND:
        return f"Beyond the paper ({label}): {TITLES[kind]}"
    if n is None:
        return f"{label}: {TITLES[kind]} (as the paper's figure for its own experiments)"
    return f"Paper Fig. {n} ({label}): {TITLES[kind]}" if kind != "environment" else f"Paper Fig. {n}: {TITLES[kind]}"


def draw(exp: Experiment, s: dict, out) -> dict[str, Path]:
    """Every figure of the experiment; returns kind -> written path."""
    written = {}

    def put(kind: str, fig):
        written[kind] = plotting.save(fig, paths.figure_path(out, paths.figure_name(kind, exp.name)))

    for q in allocation.quantities(exp):
        put(q, allocation.plot(exp, q, s[f"{q}_final"], caption(q, exp.name)))
    put("foragers", foragers.plot(s["foragers"], exp.n_runs, caption("foragers", exp.name)))
    if exp.modified:
        put("preference", preference.plot(exp, s["preference"], caption("preference", exp.name)))
    b = s["beyond"]
    put("p1_time", dynamics.plot_p1(exp, caption("p1_time", exp.name)))
    put("foragers_time", dynamics.plot_foragers(exp, b["foragers_time"], caption("foragers_time", exp.name)))
    put("deliveries", dynamics.plot_deliveries(exp, caption("deliveries", exp.name)))
    put("streaks", streaks.plot(exp, b["streaks"], caption("streaks", exp.name)))
    if "environment" in s:
        written["environment"] = plotting.save(environment.plot(exp, s["environment"], caption("environment", exp.name)),
                                             paths.figure_path(out, paths.ENVIRONMENT))
    return written
