"""The changing environments study's figures (the energy rate over time, the regret) and its report
section "When the environment changes": one computed sentence per comparison."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ...base import text
from ...stats.pvalues import ALPHA
from .design import ALLOCATIONS
from .metrics import REFERENCES, SLIDE, TOLERANCE

NAMES = {"best_fixed": "the best single fixed P1", "oracle": "the per-phase oracle", "vdr": "the VDR (paper's parameters)",
         "vdr_generalist": "the generalist VDR", "threshold_step_generalist": "the generalist step threshold",
         "threshold_sigmoid_generalist": "the generalist sigmoid threshold"}
def palette() -> dict:
    """One colour per allocation, the same in every figure."""
    import seaborn as sns

    return dict(zip(ALLOCATIONS, sns.color_palette(n_colors=len(ALLOCATIONS))))


ACCOUNTING_NAMES = {"no_resting_cost": "no resting cost", "resting_cost": "a resting cost"}


def plot_rate(r: pd.DataFrame, changes: dict[str, list[float]]):
    """Mean energy rate per window against time, one row per schedule and one column per accounting,
    one line per allocation; the changes as dotted lines."""
    import seaborn as sns

    order = [a for a in ALLOCATIONS if a in set(r["allocation"])]
    grid = sns.relplot(data=r, x="mid", y="rate", hue="allocation", hue_order=order, palette=palette(), row="schedule",
                       col="accounting",
                       kind="line", height=1.9, aspect=3.0, facet_kws={"sharey": False}, lw=0.9)
    for (name, _), ax in grid.axes_dict.items():
        for c in changes.get(name, ()):
            ax.axvline(c, color="0.5", ls=":", lw=0.8)
    grid.set_titles("{row_name}, {col_name}")
    grid.set_axis_labels("time (s)", "energy rate (per s)")
    grid.figure.suptitle("nest energy gained per second (mean over the scored runs, per window); dotted: the changes",
                         y=1.002)
    return grid.figure


def plot_regret(s: pd.DataFrame):
    """Dynamic regret (oracle's energy - the allocation's) per schedule and allocation, with its 95 % interval."""
    import matplotlib.pyplot as plt

    d = s[s["allocation"] != "oracle"].copy()
    order = [a for a in ALLOCATIONS if a in set(d["allocation"])]
    scheds = list(dict.fromkeys(d["schedule"]))
    accs = list(dict.fromkeys(d["accounting"]))
    fig, axes = plt.subplots(1, len(accs), figsize=(6.0 * len(accs), 0.45 * len(scheds) * len(order) / 3 + 1.5),
                             squeeze=False, sharey=True)
    colours = palette()
    for ax, acc in zip(axes[0], accs):
        g = d[d["accounting"] == acc]
        for k, alloc in enumerate(order):
            a = g[g["allocation"] == alloc].set_index("schedule").reindex(scheds)
            y = np.arange(len(scheds)) + (k - (len(order) - 1) / 2) * 0.8 / len(order)
            ax.errorbar(a["regret"], y, xerr=[a["regret"] - a["regret_low"], a["regret_high"] - a["regret"]], fmt="o",
                        ms=3, lw=0.8, color=colours[alloc], label=alloc)
        ax.axvline(0, color="0.4", lw=0.8)
        ax.set_yticks(range(len(scheds)), scheds)
        ax.set_title(ACCOUNTING_NAMES.get(acc, acc))
        ax.set_xlabel("regret: oracle's energy - allocation's (95 % CI)")
    axes[0][0].invert_yaxis()
    axes[0][-1].legend(fontsize=7, loc="best")
    return fig


def _n(k: int, word: str) -> str:
    return f"{k} {word}" + ("" if k == 1 else "s")


def _list(rows: pd.DataFrame) -> str:
    return ", ".join(rows["schedule"]) if len(rows) else "none"


def sentences(s: pd.DataFrame, rec: pd.DataFrame) -> list[str]:
    """One sentence per accounting, allocation and reference (and per allocation the gap and the recovery)."""
    out = []
    for acc, g in s.groupby("accounting", sort=False):
        order = ["oracle", "best_fixed"] + [a for a in ALLOCATIONS if a not in REFERENCES]
        for alloc in [a for a in order if a in set(g["allocation"])]:
            a = g[g["allocation"] == alloc]
            for ref in REFERENCES:
                if alloc == ref or (alloc == "best_fixed" and ref == "oracle"):
                    continue
                v = a[f"vs_{ref}_verdict"]
                est = a["regret"] if ref == "oracle" else a["vs_best_fixed"]
                what = "regret (oracle - it)" if ref == "oracle" else "difference (it - best fixed)"
                out.append(f"- With {ACCOUNTING_NAMES.get(acc, acc)}, {NAMES[alloc]} against {NAMES[ref]}: higher energy "
                           f"in {int((v == 'higher').sum())} of {_n(len(a), 'schedule')} ({_list(a[v == 'higher'])}), lower in "
                           f"{int((v == 'lower').sum())} ({_list(a[v == 'lower'])}), no detectable difference in "
                           f"{int((v == 'no difference').sum())}; {what} from {est.min():.3g} to {est.max():.3g}, median "
                           f"{est.median():.3g}.")
            if alloc == "oracle":
                continue
            if alloc != "best_fixed":
                out.append(_gap(acc, alloc, a))
            out.append(_recovery(acc, alloc, rec[(rec["accounting"] == acc) & (rec["allocation"] == alloc)]))
    return out


def _gap(acc: str, alloc: str, a: pd.DataFrame) -> str:
    """The gap from the best fixed P1 to the oracle that ``alloc`` closes, and its relative regret."""
    with_ = ACCOUNTING_NAMES.get(acc, acc)
    closed = a[a["gap_defined"]]["gap_closed"]
    if not len(closed):
        return f"- With {with_}, no schedule has a gap between the best fixed P1 and the oracle for {NAMES[alloc]} to close."
    rr = a["relative_regret"].dropna()
    tail = (f"; its regret is a median {100 * rr.median():.0f} % of what the oracle earns over nobody foraging "
            f"(over the {_n(len(rr), 'schedule')} where the oracle earns more than that)." if len(rr) else
            "; the oracle earns no more than nobody foraging in any schedule.")
    return (f"- With {with_}, {NAMES[alloc]} closes a median {100 * closed.median():.0f} % of the gap from the best fixed "
            f"P1 to the oracle over the {_n(len(closed), 'schedule')} with a gap (range {100 * closed.min():.0f} % to "
            f"{100 * closed.max():.0f} %; {len(a) - len(closed)} without one){tail}")


def _recovery(acc: str, alloc: str, r: pd.DataFrame) -> str:
    """After how many changes ``alloc`` recovers, and how fast."""
    with_ = ACCOUNTING_NAMES.get(acc, acc)
    ok = r[r["recovered"]]
    never = _list(r[~r["recovered"]].drop_duplicates("schedule"))
    if not len(ok):
        return f"- With {with_}, {NAMES[alloc]} recovers after none of the {_n(len(r), 'change')} (never: {never})."
    return (f"- With {with_}, {NAMES[alloc]} recovers within the phase after {len(ok)} of {_n(len(r), 'change')}, a median "
            f"{ok['recovery_s'].median():.0f} s after the change (range {ok['recovery_s'].min():.0f}-"
            f"{ok['recovery_s'].max():.0f} s; never in: {never}).")


def table(s: pd.DataFrame) -> list[str]:
    rows = [[r.accounting, r.schedule, r.allocation, f"{r.energy:.3g} [{r.energy_low:.3g}, {r.energy_high:.3g}]",
             f"{r.regret:.3g} [{r.regret_low:.3g}, {r.regret_high:.3g}]", r.vs_oracle_verdict, r.vs_best_fixed_verdict,
             "" if np.isnan(r.gap_closed) else f"{100 * r.gap_closed:.0f} %"] for r in s.itertuples()]
    return text.markdown_table(("accounting", "schedule", "allocation", "energy [95 % CI]", "regret [95 % CI]",
                                "vs oracle", "vs best fixed", "gap closed"), rows)


def section(s: pd.DataFrame, rec: pd.DataFrame, duration: float, seeds: int) -> str:
    """Markdown of "When the environment changes"."""
    lines = ["## When the environment changes", "",
             f"`make changing`: {_n(s['schedule'].nunique(), 'schedule')} of {duration:g} s "
             f"({', '.join(dict.fromkeys(s['schedule']))}), every allocation on {seeds} scored seeds. Energy: the nest's "
             "E(T) - E0 under each accounting; regret: the per-phase oracle's energy minus the allocation's; verdicts: "
             "two-sided Mann-Whitney per schedule, Holm-adjusted across the schedules (alpha "
             f"{ALPHA}); recovery: the first time the allocation's energy rate over a {SLIDE:g} s sliding window comes "
             f"within a tolerance of the oracle's over the same window ({100 * TOLERANCE:.0f} % of the spread of the "
             "oracle's phase rates in the schedule). Method: docs/analysis.md, \"When the environment changes\".", ""]
    lines += sentences(s, rec) + ["", "![regret per schedule and allocation](../changing/regret.png)", ""]
    lines += text.fold("Every schedule and allocation: energy, regret, verdicts, gap closed", table(s))
    lines += ["", "![energy rate over time](../changing/rate.png)", ""]
    return "\n".join(lines) + "\n"
