"""Where the paper's claims hold: maps, sensitivity indices, one computed sentence per claim, and
the convergence of the verdicts at the defaults (the report section of the regime study).

``write(cells, out)`` reads nothing but the cells table (``studies.regime.table``) and writes, in ``out``:

- ``regime_map_<experiment>.png``: per claim (columns) and read-out (rows, 1x, 2x, 5x the paper's
  duration), every cell at the two quantities that explain the claim (``AXES``: trips per robot x
  mean trip success q for P1's claims; P_obj-k outcomes per robot x their success fraction for
  sub-task allocation of type k; the two types' means for the preferences), coloured by its
  verdict, the default cell as a star. Theoretical lines: q = 1/2, where the VDR's expected step
  is zero (delta (q/(1-q) - (1-q)/q) = 0, docs/model.md sec. 3.3); and the streak arithmetic:
  the trips a robot whose outcomes succeed with probability q needs for an even chance of one
  streak of successes long enough to climb from p_initial to p_max (``streak_lengths.trips_needed`` with
  the cells' ``*_streak_needed_success``), and the same for failures to p_min with 1 - q.
- ``regime_indices_<experiment>.png`` and ``indices.csv``: first-order sensitivity indices of the
  key outcomes (``OUTCOMES``: fraction at each bound, bimodality coefficient, kappa, and the two
  explanatory quantities) with respect to the five inputs, from the design cells
  (``stats.sensitivity_indices``: given-data estimator, bias-corrected), per read-out.
- ``regime.json`` and ``section.md``: per claim, how many design cells reproduce it at each
  read-out; the simplest threshold rule that best separates the read-outs (design cells x 1x,
  2x, 5x) where it is reproduced from the others (``best_split``: one condition on the claim's
  explanatory quantities or an input, or, if that gains 0.05 in balanced accuracy, one
  condition on each explanatory quantity) and a sentence built from those numbers; the default
  cell's verdicts at 1x, 2x and 5x (convergence); the indices.

Nothing here is typed by hand: every number in the sentences comes from the table.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ...base import files, plotting, text
from ...base.files import jsonable
from ...report import verdicts
from ...stats import sensitivity_indices, streak_lengths
from . import design

CLAIM_LABELS = {"task_allocation": "task allocation (P1 two peaks)", "subtask_type1": "sub-task type 1 (P_obj-1 two peaks)",
                "subtask_type2": "sub-task type 2 (P_obj-2 two peaks)", "binomial_foragers": "binomial forager counts",
                "preferences": "preferences follow capabilities"}
SET_LABELS = {e: verdicts.LABELS[s] for e, s in design.EXPERIMENTS.items()}
VERDICT_ORDER = ("reproduced", "partly reproduced", "inconclusive", "not reproduced")
PALETTE = {"reproduced": "#1a7f37", "partly reproduced": "#4f9fd6", "inconclusive": "#d4a72c", "not reproduced": "#b42318"}
# claim -> (x column, y column, streak prefix for the theoretical lines); "mean" averages both types.
AXES = {"task_allocation": ("trips_per_robot", "mean_q", "p1"), "binomial_foragers": ("trips_per_robot", "mean_q", "p1"),
        "subtask_type1": ("pobj1_outcomes_per_robot", "pobj1_success", "pobj1"),
        "subtask_type2": ("pobj2_outcomes_per_robot", "pobj2_success", "pobj2"),
        "preferences": ("pobj_outcomes_per_robot", "pobj_success", "pobj1")}
AXIS_LABELS = {"trips_per_robot": "trips per robot", "mean_q": "mean trip success q (deliveries / finished trips)",
               "pobj1_outcomes_per_robot": "P_obj-1 outcomes per robot", "pobj1_success": "P_obj-1 outcome success",
               "pobj2_outcomes_per_robot": "P_obj-2 outcomes per robot", "pobj2_success": "P_obj-2 outcome success",
               "pobj_outcomes_per_robot": "P_obj outcomes per robot (mean of types)",
               "pobj_success": "P_obj outcome success (mean of types)"}
OUTCOMES = {"regime_set1": ("p1_at_min", "p1_at_max", "p1_bc", "trips_per_robot", "mean_q"),
            "regime_set2": ("p1_at_min", "p1_at_max", "p1_bc", "pobj1_bc", "pobj2_bc", "kappa", "trips_per_robot", "mean_q")}
# Quantities a claim's region may be described by: its two explanatory quantities (AXES), which
# transfer to other robots, and the inputs.
CANDIDATES = ("trips_per_robot", "mean_q", *design.INPUTS)
INDEX_BINS, INDEX_PERMUTATIONS = 8, 1000
FIGURE_DPI = 110   # the maps and heatmaps are large facet grids
CLEAR = 0.75    # below this balanced accuracy a threshold rule does not describe a region


def tidy(cells: pd.DataFrame) -> pd.DataFrame:
    """One row per (experiment, cell, read-out, claim) with its verdict and the claim's x, y."""
    c = with_means(cells)
    rows = []
    for claim, (x, y, prefix) in AXES.items():
        col = f"{claim}_verdict"
        if col not in c:
            continue
        part = c[c[col].notna()]
        rows.append(pd.DataFrame({"experiment": part["experiment"], "cell": part["cell"], "factor": part["factor"],
                                  "t": part["t"], "claim": claim, "verdict": part[col], "x": part[x], "y": part[y],
                                  "needed_up": part[f"{prefix}_streak_needed_success"],
                                  "needed_down": part[f"{prefix}_streak_needed_failure"]}))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()


def streak_lines(needed_up: int, needed_down: int, q=None) -> pd.DataFrame:
    """The streak arithmetic: per q, the trips for an even chance of a success streak of
    ``needed_up`` (to p_max) and of a failure streak of ``needed_down`` (to p_min)."""
    q = np.linspace(0.01, 0.99, 99) if q is None else np.asarray(q, float)
    return pd.DataFrame({"q": q, "to_max": streak_lengths.trips_needed(q, needed_up), "to_min": streak_lengths.trips_needed(1 - q, needed_down)})


def _sides(x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every one-threshold rule on x: thresholds (2T,), sides (2T,) and who is inside (2T, n).
    Thresholds are midpoints between consecutive distinct finite values; NaN is never inside."""
    x = np.asarray(x, float)
    v = np.unique(x[np.isfinite(x)])
    thr = (v[:-1] + v[1:]) / 2
    with np.errstate(invalid="ignore"):
        inside = np.concatenate([x[None, :] >= thr[:, None], x[None, :] <= thr[:, None]])
    return np.concatenate([thr, thr]), np.array([">="] * len(thr) + ["<="] * len(thr)), inside


def _balanced_accuracy(inside: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """Mean of the fractions of reproduced read-outs inside and of the others outside (last axis)."""
    return 0.5 * ((inside & hit).sum(-1) / hit.sum() + (~inside & ~hit).sum(-1) / (~hit).sum())


def _rule(conditions: list, inside: np.ndarray, hit: np.ndarray, ba: float) -> dict:
    return {"conditions": conditions, "balanced_accuracy": float(ba),
            "reproduced_inside": int((inside & hit).sum()), "inside": int(inside.sum()),
            "reproduced_outside": int((~inside & hit).sum()), "outside": int((~inside).sum())}


def best_split(rows: pd.DataFrame, candidates=CANDIDATES, pair: tuple | None = None, gain: float = 0.05) -> dict | None:
    """The simplest threshold rule that best separates the read-outs where a claim is reproduced
    from the others, by balanced accuracy (the mean of the fractions of reproduced read-outs
    inside and of the others outside).

    First the best single condition ``quantity >= T`` or ``<= T`` over ``candidates`` (ties to the
    earlier candidate and threshold); then, if ``pair`` names two quantities, the best conjunction
    of one condition on each, kept only when it gains at least ``gain`` in balanced accuracy.
    Returns None when every read-out, or none, is reproduced.
    """
    hit = (rows["verdict"] == "reproduced").to_numpy()
    if hit.all() or not hit.any():
        return None
    best = None
    for q in candidates:
        thr, side, inside = _sides(rows[q])
        if not len(thr):
            continue
        ba = _balanced_accuracy(inside, hit)
        i = int(np.argmax(ba))
        if best is None or ba[i] > best["balanced_accuracy"] + 1e-12:
            best = _rule([(q, str(side[i]), float(thr[i]))], inside[i], hit, ba[i])
    if pair is not None:
        (ta, sa, ia), (tb, sb, ib) = _sides(rows[pair[0]]), _sides(rows[pair[1]])
        if len(ta) and len(tb):
            both = ia[:, None, :] & ib[None, :, :]
            ba = _balanced_accuracy(both, hit)
            i, j = np.unravel_index(int(np.argmax(ba)), ba.shape)
            if best is None or ba[i, j] >= best["balanced_accuracy"] + gain:
                best = _rule([(pair[0], str(sa[i]), float(ta[i])), (pair[1], str(sb[j]), float(tb[j]))],
                             both[i, j], hit, ba[i, j])
    return best


def rule_text(split: dict) -> str:
    return " and ".join(f"{AXIS_LABELS.get(q, q).split(' (')[0]} {side} {text.number(t)}" for q, side, t in split["conditions"])


def sentence(experiment: str, claim: str, counts: dict, n_cells: int, split: dict | None, default: dict,
             verdicts_: dict | None = None) -> str:
    """One sentence, from the numbers, on where a claim holds (``verdicts_``: read-out -> verdict -> cells)."""
    where = SET_LABELS.get(experiment, experiment)
    at = ", ".join(f"{n} at {f}x" for f, n in counts.items())
    head = f"{where}, {CLAIM_LABELS[claim]}: reproduced in {at} the paper's duration, of {n_cells} design cells"
    dflt = "; in the default cell it is " + ", ".join(f"{v} at {f}x" for f, v in default.items()) if default else ""
    power = ""
    if claim == "binomial_foragers" and verdicts_ is not None:
        power = ("; 'reproduced' means shown equivalent within the margin (equivalence test of the dispersion index): "
                 + ", ".join(f"at {f}x refuted in {v.get('not reproduced', 0)}, undecided in {v.get('inconclusive', 0)}"
                             for f, v in verdicts_.items()))
    if n_cells == 0:
        return f"{where}, {CLAIM_LABELS[claim]}: the design cells are not in the store (make regime){dflt}."
    if split is None:
        total = sum(counts.values())
        return f"{head}: {'everywhere' if total == n_cells * len(counts) else 'nowhere'} in the studied region{dflt}{power}."
    s = split
    rate = s["reproduced_inside"] / s["inside"]
    verb = ("it has no clear region: the best threshold rule is" if s["balanced_accuracy"] < CLEAR
            else "it holds where" if rate >= 0.8 else "it holds mostly where" if rate >= 0.5
            else "it is found mainly where")
    return (f"{head}; {verb} {rule_text(s)} (reproduced in {s['reproduced_inside']} of the {s['inside']} read-outs "
            f"there, {s['reproduced_outside']} of the {s['outside']} elsewhere; balanced accuracy "
            f"{s['balanced_accuracy']:.2f}){dflt}{power}.")


def with_means(cells: pd.DataFrame) -> pd.DataFrame:
    """The cells with the two types' mean P_obj outcomes and success (the preferences' axes)."""
    c = cells.copy()
    if "pobj1_outcomes_per_robot" in c:
        c["pobj_outcomes_per_robot"] = c[["pobj1_outcomes_per_robot", "pobj2_outcomes_per_robot"]].mean(axis=1)
        c["pobj_success"] = c[["pobj1_success", "pobj2_success"]].mean(axis=1)
    return c


def summarise(cells: pd.DataFrame, seed: int = 0) -> dict:
    """The numbers of the section: per claim counts, split and sentence; convergence; indices."""
    out = {"factors": list(design.FACTORS), "inputs": {k: _spec(v) for k, v in design.INPUTS.items()},
           "claims": [], "convergence": [], "indices": []}
    rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
    for experiment, e in with_means(cells).groupby("experiment", sort=True):
        designed = e[e["cell"] > 0]
        n_cells = int(designed["cell"].nunique())
        dflt = e[e["cell"] == 0].set_index("factor")
        for claim in CLAIM_LABELS:
            col = f"{claim}_verdict"
            if col not in e or e[col].isna().all():
                continue
            counts = {int(f): int((g[col] == "reproduced").sum()) for f, g in designed.groupby("factor")} if n_cells else {}
            x, y, _ = AXES[claim]
            split = (best_split(designed.rename(columns={col: "verdict"}), (x, y, *design.INPUTS), pair=(x, y))
                     if n_cells else None)
            default = {int(f): dflt.loc[f, col] for f in dflt.index}
            per = {int(f): g[col].value_counts().to_dict() for f, g in designed.groupby("factor")}
            out["claims"].append({"experiment": experiment, "claim": claim, "cells": n_cells, "reproduced": counts,
                                  "verdicts": per, "split": split, "default": default,
                                  "sentence": sentence(experiment, claim, counts, n_cells, split, default, per)})
        for f, r in dflt.iterrows():
            out["convergence"].append({"experiment": experiment, "factor": int(f), "t": float(r["t"]),
                                       **{c: r.get(f"{c}_verdict") for c in CLAIM_LABELS if f"{c}_verdict" in r and r[f"{c}_verdict"] is not None},
                                       **{k: r[k] for k in ("trips_per_robot", "mean_q", "p1_at_min", "p1_at_max", "p1_bc",
                                                            "p1_dip_p", "forager_gof_p", "forager_dispersion", "forager_d_low",
                                                            "forager_d_high", "kappa") if k in r}})
        if n_cells >= 8:
            for f, g in designed.groupby("factor"):
                t = sensitivity_indices.table(g, list(design.INPUTS), [o for o in OUTCOMES[experiment] if o in g], rng,
                                  bins=INDEX_BINS, permutations=INDEX_PERMUTATIONS)
                out["indices"] += t.assign(experiment=experiment, factor=int(f)).to_dict("records")
    return jsonable(out)


def _spec(s) -> dict:
    return {"low": s.low, "high": s.high} if isinstance(s, design.Continuous) else {"levels": list(s.values)}


def plot_map(cells: pd.DataFrame, experiment: str):
    """Verdicts over the explanatory quantities, one panel per claim and read-out."""
    import seaborn as sns

    d = tidy(cells[cells["experiment"] == experiment])
    d = d.assign(readout=d["factor"].map(lambda f: f"{f}x paper's duration"), default=d["cell"] == 0)
    hue_order = [v for v in VERDICT_ORDER if v in set(d["verdict"])]
    claims = [c for c in CLAIM_LABELS if c in set(d["claim"])]
    g = sns.relplot(data=d[~d["default"]], x="x", y="y", hue="verdict", hue_order=hue_order, palette=PALETTE,
                    col="claim", col_order=claims, row="readout", kind="scatter", s=28, alpha=0.85,
                    facet_kws={"sharex": "col", "sharey": False, "margin_titles": True}, height=2.8, aspect=1.15)
    from matplotlib.ticker import NullFormatter

    for (readout, claim), ax in g.axes_dict.items():
        part = d[(d["claim"] == claim) & (d["readout"] == readout)]
        column = d.loc[(d["claim"] == claim) & (d["x"] > 0), "x"]
        up, down = int(part["needed_up"].iloc[0]), int(part["needed_down"].iloc[0])
        lines = streak_lines(up, down)
        ax.axhline(0.5, color="0.3", ls="--", lw=0.9)
        ax.plot(lines["to_max"], lines["q"], color="0.2", lw=1.0, ls="-")
        ax.plot(lines["to_min"], lines["q"], color="0.2", lw=1.0, ls=":")
        star = part[part["default"]]
        ax.scatter(star["x"], star["y"], marker="*", s=180, c=[PALETTE.get(v, "grey") for v in star["verdict"]],
                   edgecolor="k", linewidth=0.8, zorder=5)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        if len(column):
            ax.set_xlim(column.min() / 1.5, column.max() * 1.5)
        ax.set_ylim(0, 1)
    for claim, ax in zip(claims, g.axes[-1]):
        x, y, _ = AXES[claim]
        ax.set_xlabel(AXIS_LABELS[x])
    for ax, claim in zip(g.axes[:, 0], [claims[0]] * g.axes.shape[0]):
        ax.set_ylabel(AXIS_LABELS[AXES[claim][1]].split(" (")[0])
    g.set_titles(row_template="{row_name}", col_template="{col_name}")
    for ax, claim in zip(g.axes[0], claims):
        ax.set_title(CLAIM_LABELS[claim] + ("\n(equivalent / refuted / undecided)" if claim == "binomial_foragers" else ""),
                     fontsize=9)
    g.figure.suptitle(f"{SET_LABELS.get(experiment, experiment)}: verdict per cell (star: default cell)\n"
                      "dashed: q = 1/2 (VDR drift zero); solid / dotted: trips for an even chance of the\n"
                      "success / failure streak that takes the rule from p_initial to p_max / p_min", y=1.06, fontsize=10)
    return g.figure


def plot_indices(idx: pd.DataFrame, experiment: str):
    """Heatmaps of the bias-corrected first-order indices (outputs x inputs), one per read-out."""
    import seaborn as sns

    d = idx[idx["experiment"] == experiment].assign(readout=lambda x: x["factor"].map(lambda f: f"{f}x paper's duration"))

    def heat(data, **kw):
        rows = [o for o in OUTCOMES[experiment] if o in set(data["output"])]
        cols = [k for k in design.INPUTS if k in set(data["input"])]
        m = data.pivot(index="output", columns="input", values="S_corrected").loc[rows, cols]
        text = data.assign(t=[f"{s:.2f}\n[{lo:.2f}, {hi:.2f}]" if np.isfinite(s) else "" for s, lo, hi in
                              zip(data["S_corrected"], data["S_low"], data["S_high"])])
        text = text.pivot(index="output", columns="input", values="t").loc[rows, cols]
        sns.heatmap(m, vmin=0, vmax=1, cmap="viridis", annot=text, fmt="", cbar=False, ax=kw.get("ax") or None,
                    annot_kws={"fontsize": 6})

    g = sns.FacetGrid(d, col="readout", height=3.6, aspect=1.1)
    g.map_dataframe(heat)
    g.set_titles(col_template="{col_name}")
    g.set_axis_labels("input", "outcome")
    for ax in g.axes.flat:
        ax.tick_params(axis="x", labelrotation=35)
    g.figure.suptitle(f"{SET_LABELS.get(experiment, experiment)}: first-order sensitivity indices (given data, "
                      f"bias-corrected, 95 % bootstrap interval) over the design cells", y=1.03, fontsize=10)
    return g.figure


def _cell(key: str, v) -> str:
    if v is None or isinstance(v, float):
        return text.number(v, 6 if key in ("t", "factor") else 3)
    return f"{v:g}" if key in ("t", "factor") else str(v)


def counts_table(s: dict) -> list[str]:
    """Markdown lines: per set, claim and read-out, the design cells of each verdict (and the default cell's)."""
    rows = []
    for c in s["claims"]:
        if not c["cells"]:
            continue
        for f, v in c["verdicts"].items():
            rows.append([SET_LABELS.get(c["experiment"], c["experiment"]), CLAIM_LABELS[c["claim"]], f"{f}x",
                         *(str(v.get(k, 0)) for k in VERDICT_ORDER), str(c["default"].get(f, c["default"].get(int(f), "")))])
    if not rows:
        return []
    return text.markdown_table(("set", "claim", "read-out", *VERDICT_ORDER, "default cell"), rows)


def markdown(s: dict, figures: dict) -> str:
    """The report section "Where the paper's claims hold" (figure links relative to report/): the
    counts table and the maps first, then the sentences, the convergence, the indices folded."""
    n = max((c["cells"] for c in s["claims"]), default=0)
    lines = ["## Where the paper's claims hold", "",
             "A space-filling design over what the paper leaves unstated (`make regime`, docs/analysis.md, "
             "\"Regime study\"); each claim's verdict per cell by the report's own rules, unadjusted (the binomial claim: "
             "shown equivalent, refuted or undecided by the equivalence test of the dispersion index). Inputs: "
             + "; ".join(f"`{k}` " + (f"{v['low']:g}-{v['high']:g}" if "low" in v else "levels " + ", ".join(f"{x:.4g}" for x in v["levels"]))
                         for k, v in s["inputs"].items()) + ".", ""]
    table = counts_table(s)
    if table:
        lines += [f"Design cells ({n}) per verdict, by read-out (multiples of the paper's duration):", "", *table, ""]
    maps = {k: v for k, v in figures.items() if k.startswith("map_")}
    for name, path in maps.items():
        lines += [f"![{name}](../regime/{Path(path).name})", ""]
    lines += [f"- {c['sentence']}" for c in s["claims"]]
    lines += ["", "### Convergence at the defaults", "",
              "Each claim's verdict in the default cell at 1x, 2x and 5x the paper's duration (the same runs, "
              "read at three times; the 1x values are the paper's experiment):", ""]
    conv = pd.DataFrame(s["convergence"])
    if len(conv):
        ids = [c for c in CLAIM_LABELS if c in conv]
        cols = ["experiment", "factor", "t", *ids, "trips_per_robot", "mean_q", "p1_at_min", "p1_at_max", "p1_dip_p", "p1_bc",
                "forager_dispersion", "forager_d_low", "forager_d_high"]
        cols = [c for c in cols if c in conv]
        lines += text.markdown_table(cols, [[_cell(k, v) for k, v in r.items()] for r in conv[cols].to_dict("records")])
    rest = [line for name, path in figures.items() if name not in maps for line in (f"![{name}](../regime/{Path(path).name})", "")]
    if s["indices"]:
        top = pd.DataFrame(s["indices"]).dropna(subset=["S_corrected"])
        top = top[top["factor"] == design.FACTORS[0]].sort_values("S_corrected", ascending=False)
        body = ["Largest first-order indices at the paper's duration (bias-corrected, 95 % bootstrap interval; "
                "permutation p; SALib's RBD-FAST with its interval beside):", ""]
        for e, g in top.groupby("experiment"):
            best = g.groupby("output").head(1)
            body.append(f"- {SET_LABELS.get(e, e)}: " + "; ".join(
                f"{r.output}: {r.input} {r.S_corrected:.2f} [{r.S_low:.2f}, {r.S_high:.2f}] (p {r.p_value:.3g}; "
                f"RBD-FAST {r.S_rbd:.2f} [{r.S_rbd_low:.2f}, {r.S_rbd_high:.2f}])" for r in best.itertuples()))
        lines += ["", *text.fold("Sensitivity indices of the regime study", rest + body)]
    elif rest:
        lines += [""] + rest
    return "\n".join(lines) + "\n"


def write(cells: pd.DataFrame, out, seed: int = 0) -> dict:
    """regime.json, section.md, indices.csv and the figures in ``out``; returns name -> path."""
    out = Path(out)
    s = summarise(cells, seed)
    paths = {}
    for e in sorted(cells["experiment"].unique()):
        if (cells.loc[cells["experiment"] == e, "cell"] > 0).any():
            paths[f"map_{e}"] = plotting.save(plot_map(cells, e), out / f"regime_map_{e}.png", dpi=FIGURE_DPI)
    if s["indices"]:
        idx = pd.DataFrame(s["indices"])
        paths["indices_csv"] = files.write_csv(idx, out / "indices.csv")
        for e in sorted(idx["experiment"].unique()):
            paths[f"indices_{e}"] = plotting.save(plot_indices(idx, e), out / f"regime_indices_{e}.png", dpi=FIGURE_DPI)
    figures = {k: v for k, v in paths.items() if str(v).endswith(".png")}
    paths["json"] = files.write_json(out / "regime.json", dict(s, figures={k: v.name for k, v in figures.items()}))
    paths["section"] = files.write_text(out / "section.md", markdown(s, figures))
    return paths
