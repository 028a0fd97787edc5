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


VERDICTS_FIGURE = "verdicts"


def verdict_figure(summaries: dict[str, dict]):
    """The report's findings at a glance, from the summaries: left, each binomial claim's dispersion
    index with its 90 % interval against the margin [1/m, m]; right, each two-peaks claim's observed
    shares at p_min and p_max against h, the share at each bound its test detects with 80 %."""
    import numpy as np

    fig, (a, b) = plotting.figure(1, 2, size=(11, 3.6), gridspec_kw={"width_ratios": [1, 1.3]})
    rows = [(LABELS.get(e, e), s["foragers"]["equivalence"]) for e, s in summaries.items()
            if s.get("foragers", {}).get("equivalence", {}).get("decision") not in (None, "undefined")]
    m = next((eq["margin"] for _, eq in rows), None)
    if m:
        a.axvspan(1 / m, m, color="tab:green", alpha=0.12, label=f"margin [1/{m:g}, {m:g}]")
    a.axvline(1.0, color="0.3", ls="--", lw=0.8)
    for i, (label, eq) in enumerate(rows):
        a.errorbar([eq["dispersion"]], [i], xerr=[[eq["dispersion"] - eq["low"]], [eq["high"] - eq["dispersion"]]],
                   fmt="o", color="k", capsize=4)
        a.text(eq["high"] * 1.08, i, eq["decision"], va="center", fontsize=9)
    a.set_xscale("log")
    ticks = [0.25, 0.5, 1, 2, 4, 8]
    a.set_xticks(ticks, [f"{t:g}" for t in ticks])
    a.minorticks_off()
    a.set_xlim(0.2, 12)
    a.set_yticks(range(len(rows)), [r[0] for r in rows])
    a.set_ylim(-0.7, len(rows) - 0.3)
    a.set_xlabel("dispersion index D of the forager counts (90 % interval)")
    a.set_title("binomial claims: equivalence within the margin", fontsize=10)
    a.legend(loc="lower left", fontsize=8)
    peaks = [(f"{LABELS.get(e, e)} {v['summary_key'].removesuffix('_final')}", s[v["summary_key"]], v["power"])
             for e, s in summaries.items() for v in s["verdicts"] if v["kind"] == "two_peaks" and v.get("power")]
    y = np.arange(len(peaks))
    for i, (_, q, pw) in enumerate(peaks):
        b.scatter([q["at_min"] / q["n"]], [i + 0.12], marker="<", color="tab:blue", label="observed at p_min" if not i else None)
        b.scatter([q["at_max"] / q["n"]], [i - 0.12], marker=">", color="tab:red", label="observed at p_max" if not i else None)
        if pw["detectable"] is not None:
            b.scatter([pw["detectable"]], [i], marker="|", s=300, color="k", label="detected with 80 % (h)" if not i else None)
    b.set_yticks(y, [p[0] for p in peaks])
    b.set_xlim(-0.01, 0.55)
    b.set_xlabel("share of the robots at a bound")
    b.set_title(f"two-peaks claims: observed shares and the power at {peaks[0][2]['runs'] if peaks else '?'} runs", fontsize=10)
    b.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    fig.tight_layout()
    return fig
