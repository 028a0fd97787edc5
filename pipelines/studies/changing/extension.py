"""The generalist and specialist comparisons as the report shows them: ``generalist_map.png`` and
``adaptation_extension.md`` (appended to "When adaptation pays"), computed from the tables of
``generalist.table``, ``generalist.tuning_summary`` and ``specialist.table``; no number is written by hand."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

from ...base import plotting
from ...base.text import fold, markdown_table, number

NAMES = {"fixed": "the fixed-P1 generalist", "vdr": "the VDR generalist", "constant": "the constant-delta generalist",
         "threshold_step": "the step-threshold generalist", "threshold_sigmoid": "the sigmoid-threshold generalist"}
ACCOUNTING_NAMES = {"no_resting_cost": "without a resting cost", "resting_cost": "with a resting cost"}
MARK = {"higher": "+", "lower": "-", "no difference": "", "": ""}


def supply_label(supply: str, rate) -> str:
    return "respawn" if supply == "respawn" else f"rate {rate:g}/s"


def plot_map(gen: pd.DataFrame, path) -> Path:
    """The share of the gap per cell over N x supply, one row of panels per family, one column per
    accounting and speed; + / - the net-energy verdict against the fixed generalist; x: gap <= 0."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    d = gen.assign(supply_label=[supply_label(s, r) for s, r in zip(gen["supply"], gen["supply_rate"])],
                   panel=[f"{ACCOUNTING_NAMES[a]}, {v:g} m/s" for a, v in zip(gen["accounting"], gen["speed"])])
    order = sorted(set(d["supply_label"]), key=lambda s: (s != "respawn", float(s.split()[1][:-2]) if s != "respawn" else 0))
    d["text"] = [("x" if not g else f"{s:.2f}{MARK[v]}") + ("*" if t else "")
                 for s, v, g, t in zip(d["share"], d["vs_fixed_verdict"].fillna(""), d["gap_positive"], d["training"])]

    def heat(data, **kw):
        m = data.pivot(index="supply_label", columns="n_robots", values="share").reindex(order)
        txt = data.pivot(index="supply_label", columns="n_robots", values="text").reindex(order)
        ax = plt.gca()
        ax.set_facecolor("lightgrey")            # no share (gap <= 0): grey, marked x
        sns.heatmap(m, annot=txt, fmt="", cmap="RdYlGn", vmin=-0.5, vmax=1.0, cbar=False, annot_kws={"fontsize": 6}, ax=ax)
        for i, j in zip(*np.nonzero(m.isna().to_numpy() & txt.notna().to_numpy())):
            ax.text(j + 0.5, i + 0.5, txt.iat[i, j], ha="center", va="center", fontsize=6)

    grid = sns.FacetGrid(d, row="family", col="panel", height=2.2, aspect=1.6,
                         row_order=[f for f in NAMES if f in set(d["family"])])
    grid.map_dataframe(heat)
    grid.set_titles("{row_name}: {col_name}", size=8)
    grid.set_axis_labels("robots N", "supply")
    grid.figure.suptitle("share of the gap from nobody foraging (0) to the cell's best fixed P1 (1), scored seeds; "
                         "+/-: net energy higher/lower than the fixed generalist (Holm-adjusted Mann-Whitney, alpha 0.05); "
                         "*: training cell; x: gap <= 0 (no foraging pays), no share", y=1.02, fontsize=8)
    return plotting.save(grid.figure, path)


def _quartiles(x: pd.Series) -> str:
    x = x.dropna()
    if x.empty:
        return "no cell with a share"
    q = np.quantile(x, [0.25, 0.5, 0.75])
    return f"median share {number(q[1] * 100, 3)} % (quartiles {number(q[0] * 100, 3)}-{number(q[2] * 100, 3)} %)"


def _counts(v: pd.Series) -> str:
    c = v.value_counts()
    return (f"higher in {int(c.get('higher', 0))}, lower in {int(c.get('lower', 0))}, no difference in "
            f"{int(c.get('no difference', 0))} of {len(v)} cells")


def markdown(gen: pd.DataFrame, tun: pd.DataFrame, spec: Optional[pd.DataFrame]) -> str:
    """adaptation_extension.md: one computed sentence per comparison, the tuning table, the specialists."""
    lines = ["### Generalist and specialist settings", "",
             "Deployed with one setting chosen without knowing the cell (tuned over the training cells, "
             "`outputs/changing/tune/`), does an adaptive family beat the best single fixed P1 (the fixed generalist), "
             "and how close does it come to each cell's best fixed P1 (the oracle)? Net energy on the scored seeds, "
             "Mann-Whitney per cell, Holm across the cells of a comparison; the share of the gap from nobody foraging "
             "to the oracle over the cells where the gap is positive (`generalist.parquet`, `generalist_map.png`).", ""]
    for acc, g in gen.groupby("accounting", sort=False):
        excluded = int((~g.drop_duplicates("cell")["gap_positive"]).sum())
        lines.append(f"**{ACCOUNTING_NAMES[acc].capitalize()}** ({excluded} of {g['cell'].nunique()} cells have no "
                     f"positive gap and no share):")
        lines.append("")
        for f, h in g.groupby("family", sort=False):
            pos = h[h["gap_positive"]]
            held = pos.loc[~pos["training"], "share"]
            parts = [f"- {NAMES[f]}{' (tuned with a resting cost)' if h['tuned_under'].iat[0] != acc else ''}: "
                     f"{_quartiles(pos['share'])} over the {len(pos)} cells with a gap, {_quartiles(held)} over the "
                     f"{len(held)} held-out ones"]
            if f != "fixed":
                parts.append(f"against the fixed generalist {_counts(h['vs_fixed_verdict'])}")
            parts.append(f"against the oracle {_counts(h['vs_oracle_verdict'])}")
            lines.append("; ".join(parts) + ".")
        lines.append("")
    rows = [[r.tuning, str(r.trials), str(r.failed), number(r.tuning_score), number(r.held_out_score),
             number(r.optimism), number(r.scored_training_share), number(r.scored_held_out_share)]
            for r in tun.itertuples()]
    lines += fold("The tunings: score on the tuning and held-out seeds, and on the scored seeds", markdown_table(
        ["tuning", "trials", "failed", "tuning score", "held-out score", "optimism", "scored share (training)",
         "scored share (held-out cells)"], rows))
    if spec is not None and len(spec):
        lines += ["", "**Specialists** (tuned per cell, with a resting cost; `specialist.parquet`):", ""]
        for f, h in spec.groupby("family", sort=False):
            lines.append(f"- {NAMES[f].replace(' generalist', '')} tuned per cell: {_quartiles(h['share'])} over "
                         f"{len(h)} cells; against the cell's best fixed P1 {_counts(h['vs_oracle_verdict'])}.")
        v = spec[spec["family"] == "vdr"]
        if len(v) and "p_min" in v:
            below = int(v["p_min_below_paper"].sum())
            lines.append(f"- Was p_min the limit? The tuned VDR's p_min lies below the paper's 0.002 in {below} of "
                         f"{len(v)} cells (from {number(v['p_min'].min())} to {number(v['p_min'].max())}); the cells' "
                         f"best fixed P1: {', '.join(number(p) for p in v['best_p1'])}.")
        lines += [""] + fold("The specialists per cell", markdown_table(
            ["family", "cell", "best fixed P1", "share", "95 % interval", "vs oracle", "parameters"],
            [[r.family, r.cell, number(r.best_p1), number(r.share), f"{number(r.share_low)} to {number(r.share_high)}",
              r.vs_oracle_verdict, r.parameters] for r in spec.itertuples()]))
    return "\n".join(lines) + "\n"
