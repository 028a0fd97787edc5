"""The adaptation study's figures and its report section "When adaptation pays"."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ...base import text
from ...stats.pvalues import ALPHA
from .design import ADAPTIVE, BOOTSTRAP, COMPARISONS, METRICS, THRESHOLDS
from .gain import scored


def supply_label(supply: str, rate) -> str:
    return "respawn" if supply == "respawn" else f"rate {rate:g}/s"


def supply_order(eff: pd.DataFrame) -> list[str]:
    keys = eff[["supply", "supply_rate"]].drop_duplicates()
    keys = keys.assign(o=keys["supply_rate"].fillna(np.inf)).sort_values("o")
    return [supply_label(s, r) for s, r in zip(keys["supply"], keys["supply_rate"])]


def tidy(eff: pd.DataFrame, best: pd.DataFrame, p_initial: float) -> pd.DataFrame:
    """The scored runs of every allocation (``gain.scored``), one row per run and read-out, labelled."""
    parts = [a.assign(allocation=name.replace("_", " "))
             for _, _, alloc in scored(eff, best, p_initial) for name, a in alloc.items()]
    out = pd.concat(parts, ignore_index=True)
    out["supply_label"] = [supply_label(s, r) for s, r in zip(out["supply"], out["supply_rate"])]
    return out


def plot_efficiency(t: pd.DataFrame, metric: str, factor: int):
    """``metric`` against N per supply (columns) and speed (rows) at one read-out; the best fixed
    allocation as a grey band (its 95 % interval over runs)."""
    import seaborn as sns

    d = t[t["factor"] == factor].dropna(subset=[metric])
    grid = sns.relplot(data=d[d["allocation"] != "best fixed"], x="n_robots", y=metric, hue="allocation",
                       style="allocation", col="supply_label", row="speed", kind="line", markers=True,
                       errorbar=("ci", 95), n_boot=BOOTSTRAP, seed=0, height=2.8, aspect=1.1,
                       col_order=supply_order(d), facet_kws={"sharey": False})
    for (speed, sup), ax in grid.axes_dict.items():
        g = d[(d["allocation"] == "best fixed") & np.isclose(d["speed"], speed) & (d["supply_label"] == sup)]
        sns.lineplot(data=g, x="n_robots", y=metric, ax=ax, color="0.55", errorbar=("ci", 95), n_boot=BOOTSTRAP,
                     seed=0, err_kws={"alpha": 0.35}, lw=0.8, legend=False)
        ax.set_xscale("log")
        ns = sorted(d["n_robots"].unique())
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
    grid.set_titles("{row_name} m/s, {col_name}")
    grid.set_axis_labels("robots N (3 m arena)", {"efficiency": "items per robot-second out",
                                                  "net_energy": "net energy (robot-seconds)",
                                                  "dry_fraction": "share of the run the nest is dry"}[metric])
    grid.figure.suptitle(f"{metric.replace('_', ' ')} at {factor}x the paper's duration; grey band: best fixed P1 "
                         f"(held-out selection), mean and 95 % CI over runs", y=1.03)
    return grid.figure


def plot_map(gain_: pd.DataFrame, order: list[str], allocation: str = "vdr"):
    """``allocation`` / best fixed efficiency ratio and net-energy verdict over N x supply, per speed and read-out."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    d = gain_.assign(supply_label=[supply_label(s, r) for s, r in zip(gain_["supply"], gain_["supply_rate"])])
    c = f"{allocation}_vs_best_fixed_efficiency"
    mark = {"higher": "+", "lower": "-", "no difference": ""}
    d["text"] = [f"{r:.2f}{mark[v]}" for r, v in zip(d[f"{c}_ratio"], d[f"{allocation}_vs_best_fixed_net_energy_verdict"])]

    def heat(data, **kw):
        m = data.pivot(index="supply_label", columns="n_robots", values=f"{c}_ratio").reindex(order)
        txt = data.pivot(index="supply_label", columns="n_robots", values="text").reindex(order)
        sns.heatmap(m, annot=txt, fmt="", cmap="RdBu", center=1.0, vmin=0.5, vmax=1.5, cbar=False,
                    annot_kws={"fontsize": 7}, ax=plt.gca())

    grid = sns.FacetGrid(d, row="factor", col="speed", height=2.8, aspect=1.5)
    grid.map_dataframe(heat)
    grid.set_titles("read at {row_name}x the paper's duration, {col_name} m/s")
    grid.set_axis_labels("robots N", "supply")
    grid.figure.suptitle(f"efficiency of {allocation} / best fixed P1 (colour, number); net energy of {allocation} against the best "
                         "fixed P1: + higher, - lower (Holm-adjusted Mann-Whitney, alpha 0.05); blank: the best fixed P1 is 0 "
                       "(no robot out, efficiency undefined)", y=1.05, fontsize=9)
    return grid.figure


def _where(rows: pd.DataFrame) -> str:
    if rows.empty:
        return "none"
    parts = []
    for (speed, lab), g in rows.groupby(["speed", "supply_label"], sort=False):
        parts.append(f"{lab} at {speed:g} m/s (N = {', '.join(str(n) for n in sorted(g['n_robots']))})")
    return "; ".join(parts)


NAMES = {"vdr": "the VDR", "constant": "the constant-delta rule", "fixed_p_initial": "fixed P1 = p_initial",
         "best_fixed": "the best fixed P1", "threshold_step": "the step threshold (threshold_step)",
         "threshold_sigmoid": "the sigmoid threshold (threshold_sigmoid)",
         "threshold_learn": "the learnt sigmoid threshold (threshold_learn)"}


def dry_table(dry_: pd.DataFrame, paper_duration: float) -> list[str]:
    """Markdown lines: the nest's risk of running dry per allocation and read-out, over the cells."""
    every = dry_["nest_sample_s"].max()
    lines = ["### The nest's risk of running dry", "",
             f"The nest's energy E (docs/model.md sec. 6, the model's default costs) in every run, from the store's "
             f"`nest` table, sampled every {every:g} s (`record.every`): the resolution of the share of the window "
             f"with E <= 0 and of the first time E <= 0 (it fell to 0 in the {every:g} s before). Per allocation "
             "and read-out, over the cells: the mean share of the window dry, the share of the runs that ever run "
             "dry, the median over the cells of the median first time dry (over the runs that ran dry), the cells "
             "where more than half the runs run dry.", "",
             "| allocation | read-out | share of the window dry | runs ever dry | median first time dry (s) | "
             "cells mostly dry |", "|---|---|---|---|---|---|"]
    order = {name: i for i, name in enumerate(NAMES)}
    d = dry_.assign(o=dry_["allocation"].map(order)).sort_values(["o", "factor"])
    for (name, f), g in d.groupby(["allocation", "factor"], sort=False):
        ever = (g["ever_dry_share"] * g["runs"]).sum() / g["runs"].sum()
        first = g["first_dry_median_s"].median()
        lines.append(f"| {name} | {f}x ({f * paper_duration:g} s) | {g['dry_fraction_mean'].mean():.2f} | "
                     f"{100 * ever:.0f} % | {'never' if np.isnan(first) else f'{first:.0f}'} | "
                     f"{int((g['ever_dry_share'] > 0.5).sum())} of {len(g)} |")
    return lines + [""]


def summary_table(d: pd.DataFrame, paper_duration: float) -> list[str]:
    """Markdown lines: per comparison, metric and read-out the cells where the first allocation is
    higher / lower / not detectably different, the median estimate; per allocation the gap closed."""
    rows = []
    for a_name, b_name in COMPARISONS:
        for metric, how in METRICS.items():
            for f, g in d.groupby("factor"):
                v = g[f"{a_name}_vs_{b_name}_{metric}_verdict"]
                est = g[f"{a_name}_vs_{b_name}_{metric}_{how}"]
                rows.append([f"{NAMES[a_name]} vs {NAMES[b_name]}", metric.replace("_", " "), f"{f}x",
                             str(int((v == "higher").sum())), str(int((v == "lower").sum())),
                             str(int((v == "no difference").sum())), f"{how} {est.median():.3g}"])
    gap = []
    for a_name in ADAPTIVE + tuple(THRESHOLDS):
        for f, g in d.groupby("factor"):
            closed = g[f"{a_name}_gap_closed"].dropna()
            if len(closed):
                gap.append([NAMES[a_name], f"{f}x", str(len(closed)), f"{100 * closed.median():.0f} %",
                            f"{100 * closed.quantile(0.25):.0f} % - {100 * closed.quantile(0.75):.0f} %"])
    out = ["Cells per verdict (two-sided Mann-Whitney, Holm across the cells), by comparison, metric and read-out "
           f"(x {paper_duration:g} s):", "",
           *text.markdown_table(("comparison", "metric", "read-out", "higher", "lower", "no difference", "median"), rows)]
    if gap:
        out += ["", "Gap in net energy between fixed P1 = p_initial and the best fixed P1 closed by each allocation, over "
                "the cells with a gap:", "",
                *text.markdown_table(("allocation", "read-out", "cells", "median closed", "quartiles"), gap)]
    return out


def section(gain_: pd.DataFrame, settle: pd.DataFrame, paper_duration: float, dry_: pd.DataFrame) -> str:
    """Markdown of "When adaptation pays": the counts table (``summary_table``) and the map first,
    then, folded per read-out, one computed sentence per comparison and metric with its cells, the
    settling time, the table of the nest's risk of running dry (``dry_table`` of ``gain.dry``)."""
    d = gain_.assign(supply_label=[supply_label(s, r) for s, r in zip(gain_["supply"], gain_["supply_rate"])])
    n_cells = d.groupby("factor").size().max()
    lines = ["## When adaptation pays", "",
             f"`make adaptation`: Set I in its fixed 3 m arena, {d['n_robots'].nunique()} group sizes "
             f"(N = {', '.join(str(n) for n in sorted(d['n_robots'].unique()))}), {d['speed'].nunique()} speeds, "
             f"{d[['supply', 'supply_rate']].drop_duplicates().shape[0]} supplies: {n_cells} cells, read at "
             + " and ".join(f"{f}x ({f * paper_duration:g} s)" for f in sorted(d['factor'].unique()))
             + ". The best fixed P1 maximises the mean net energy on held-out seeds; every comparison is on the "
             "scored seeds, two-sided Mann-Whitney per cell, Holm-adjusted across the cells (alpha "
             f"{ALPHA}). Method: docs/analysis.md, \"When adaptation pays\".", ""]
    lines += summary_table(d, paper_duration) + ["", "![vdr / best fixed over N x supply](../adaptation/map.png)", ""]
    for f, g in d.groupby("factor"):
        body = []
        for a_name, b_name in COMPARISONS:
            for metric in METRICS:
                v = g[f"{a_name}_vs_{b_name}_{metric}_verdict"]
                hi, lo = g[v == "higher"], g[v == "lower"]
                how = METRICS[metric]
                est = g[f"{a_name}_vs_{b_name}_{metric}_{how}"]
                body.append(f"- {NAMES[a_name]} against {NAMES[b_name]}, {metric.replace('_', ' ')}: higher in "
                            f"{len(hi)} of {len(g)} cells, lower in {len(lo)}, no detectable difference in "
                            f"{len(g) - len(hi) - len(lo)} ({how} of the means from {est.min():.3g} to {est.max():.3g}, "
                            f"median {est.median():.3g}). Higher: {_where(hi)}. Lower: {_where(lo)}.")
        for a_name in ADAPTIVE + tuple(THRESHOLDS):
            closed = g[f"{a_name}_gap_closed"].dropna()
            if len(closed):
                body.append(f"- Of the gap in net energy between fixed P1 = p_initial and the best fixed P1, "
                            f"{NAMES[a_name]} closes a median {100 * closed.median():.0f} % over the {len(closed)} "
                            f"cells with a gap (quartiles {100 * closed.quantile(0.25):.0f} % and "
                            f"{100 * closed.quantile(0.75):.0f} %).")
        at = lambda e: g[g["best_at_edge"] == e]
        body.append(f"- The best fixed P1 is 0 (no fixed allocation makes foraging pay) in {len(at('zero'))} of "
                    f"{len(g)} cells ({_where(at('zero'))}); 1 (everyone out) in {len(at('one'))} ({_where(at('one'))}); "
                    f"the smallest positive P1 of the grid in {len(at('smallest'))} ({_where(at('smallest'))}); "
                    f"an end of a grid without the bounds in {len(at('lowest')) + len(at('highest'))}.")
        lines += text.fold(f"At {f}x the paper's duration ({f * paper_duration:g} s): every comparison, cell by cell", body)
        lines.append("")
    s = settle.dropna(subset=["settle_s"])
    if len(s):
        lines += [f"How long adaptation takes: the mean P1 of the VDR runs settles (stays within 10 % of its distance "
                  f"from its final level) after a median of {s['settle_s'].median():.0f} s over the cells (range "
                  f"{s['settle_s'].min():.0f}-{s['settle_s'].max():.0f} s; the paper's duration is {paper_duration:g} s); "
                  f"it never settles within the run in {settle['settle_s'].isna().sum()} cells.", ""]
    lines += dry_table(dry_, paper_duration)
    lines += ["![efficiency against N](../adaptation/efficiency.png)", "",
              "![net energy against N](../adaptation/net_energy.png)", "",
              "![the nest's dry share against N](../adaptation/dry.png)", ""]
    for name in THRESHOLDS:
        lines += [f"![{name} / best fixed over N x supply](../adaptation/map_{name}.png)", ""]
    return "\n".join(lines) + "\n"
