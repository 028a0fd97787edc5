"""Generalist settings: one setting per allocation family, chosen without knowing the cell (issue 29, item 2).

Each family (``FAMILIES``) is tuned with forage's sweeper (``hydra/sweeper=tune``, one process of
``python -m forage -m`` per tuning, one per core at a time, ``tune``) over the ``TRAINING`` cells of
the adaptation design (``pipelines.studies.adaptation.design``: N x speed x supply in the Set I
arena, runs of its full 900 s), on the tuning seeds 10000.., the top trials re-scored on the
held-out seeds 20000..; the trial's value is the mean over the cells of the share of each cell's gap
from nobody foraging to its best fixed P1 (``objective``). ``fixed``, ``vdr`` and ``constant`` are
tuned once per accounting (``forage.measures.ACCOUNTINGS``), the thresholds under ``resting_cost``
only (their stimulus is the nest's energy: without a resting cost it never grows) and scored under
both from the same runs. ``run`` scores every chosen setting on every cell of the adaptation study
on the scored seeds 0..19 (``experiment=generalist``), with the best fixed P1 of each cell and
accounting where the adaptation study has not run it (its stage 2 chose for ``no_resting_cost``);
``analyse`` writes ``<out>/changing/``: ``generalist.parquet``, ``tuning.parquet``,
``generalist_map.png``, ``specialist.parquet`` and ``adaptation_extension.md`` (``extension``: the
map and the text the report appends to "When adaptation pays"), and each tuning's ``best_value.png``
(``python -m pipelines.tuning``). ``tune``, ``run`` and ``analyse`` do the specialists' part too
(``specialist``; ``specialists=False`` leaves it out). The module layout: ``objective`` (references,
the share, the tuner's combine function, the comparisons), ``families`` (search spaces, one tuning's
process, the chosen setting, configs), ``generalist``, ``specialist``, ``extension``.

Outputs of the tunings: ``<out>/changing/tune/<family>-<accounting>/`` (trials.parquet, best.yaml,
journal.log: forage/tune/outputs.py), with ``references-<accounting>.parquet`` beside them (the
references ``objective.combine`` reads, named by ``objective.REFERENCES_ENV``).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from forage.config import from_dict
from forage.measures import ACCOUNTINGS

from ...base import cli, files
from ...base.load import MissingData
from .. import tuning as tuning_figure
from . import extension, objective, specialist
from .families import (FAMILIES, HELD_OUT, THRESHOLD_ACCOUNTING, THRESHOLDS, TOP, TRIALS, TUNING_LANES, TUNING_SEEDS,
                       chosen, configs_of, single_duration, tune_dir, tune_many, write_references)

log = logging.getLogger(__name__)
__all__ = ["FAMILIES", "TUNINGS", "TRAINING", "tune", "settings", "run", "analyse"]
# (family, accounting) of every tuning: the thresholds under the resting cost only.
TUNINGS = tuple((f, a) for f in FAMILIES for a in ACCOUNTINGS if f not in THRESHOLDS or a == THRESHOLD_ACCOUNTING)
TUNE, SCORE = "generalist_tune", objective.ORACLE_EXPERIMENT   # experiment labels (conf/experiment/)
SEEDS = 20
# Training cells (N, speed, supply, rate): every N once, both speeds, every supply, each with a
# positive gap under both accountings (checked by ``tune``: the scarce supply pays at 0.3 m/s from
# N = 60 on only); the other 56 cells are held out.
TRAINING = ((2, 0.1, "respawn", None), (15, 0.1, "rate", 0.05), (40, 0.1, "rate", 0.25), (80, 0.1, "respawn", None),
            (5, 0.3, "rate", 0.25), (25, 0.3, "respawn", None), (60, 0.3, "rate", 0.01), (10, 0.3, "rate", 0.05))


def training_cells(refs: pd.DataFrame, cells: Sequence) -> list[str]:
    """The cell strings of ``cells``, each checked to have a positive gap under both accountings."""
    texts = [objective.cell_overrides(*c) for c in cells]
    for t in texts:
        got = refs[refs["cell"] == t]
        if len(got) != len(ACCOUNTINGS):
            raise MissingData(f"training cell {t!r}: no held-out grid runs of the adaptation study; run: "
                              f"python -m pipelines.adaptation run")
        bad = got[~got["gap_positive"]]
        if len(bad):
            raise ValueError(f"training cell {t!r}: its gap is <= 0 under {', '.join(bad['accounting'])} (best fixed "
                             f"P1 0: no foraging pays): choose a cell with a positive gap")
    return texts


def tune(root, out, n_jobs: Optional[int] = None, trials: int = TRIALS, seeds: int = TUNING_SEEDS,
         held_out: int = HELD_OUT, top: int = TOP, cells: Sequence = TRAINING, tunings: Sequence = TUNINGS,
         batch: Optional[int] = None, specialists: bool = True, specialist_cells: Sequence = specialist.CELLS,
         specialist_families: Sequence[str] = specialist.FAMILIES, lanes: Optional[int] = TUNING_LANES) -> dict:
    """Every tuning of ``tunings`` and, with ``specialists``, ``specialist.tunings`` (``families.tune_many``:
    ``lanes`` at a time, by default one per core, one process each; resumable): the references from
    the adaptation study's grid first (``objective.references``, written beside the tunings). The
    lanes take the longest tunings first, so the short ones come last and the lanes finish together:
    the generalists (8 cells) before the specialists (1 cell), the specialists of the crowded cells
    first, and of each the thresholds first (every robot searches, the longest runs). Returns name ->
    folder and seconds, the generalists in the order of ``tunings``, then the specialists."""
    for key, value, low in (("trials", trials, 1), ("seeds", seeds, 1), ("held_out", held_out, 0), ("top", top, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{key}={value!r}: must be an integer >= {low}")
    refs = objective.references(root)
    texts, duration = training_cells(refs, cells), single_duration(refs)     # checked before anything is written
    jobs = [(f"{f}-{a}", f, a, texts, duration, TUNE) for f, a in tunings]
    if specialists:
        jobs += specialist.tunings(refs, specialist_cells, specialist_families)
    write_references(refs, out)
    threshold_first = lambda job: job[1] not in THRESHOLDS
    robots = dict(zip(refs["cell"], refs["n_robots"]))
    crowded_first = lambda job: (-robots[job[3][0]], threshold_first(job))
    order = sorted(jobs[:len(tunings)], key=threshold_first) + sorted(jobs[len(tunings):], key=crowded_first)
    got = tune_many(root, out, order, lanes, n_jobs=n_jobs, trials=trials, seeds=seeds, held_out=held_out, top=top,
                    batch=batch)
    return {job[0]: got[job[0]] for job in jobs}


def settings(out, tunings: Sequence = TUNINGS) -> dict:
    """(family, accounting) -> the overrides of the chosen setting (``families.chosen``: its best.yaml),
    the nest's included for the thresholds, whose one setting (tuned under ``THRESHOLD_ACCOUNTING``)
    is given under both accountings (scored under both from the same runs).

    Raises:
        MissingData: a tuning is missing, naming the command that makes it.
    """
    got = {}
    for f, a in tunings:
        got[(f, a)] = chosen(tune_dir(out) / f"{f}-{a}")
        if f in THRESHOLDS:
            got.update({(f, other): got[(f, a)] for other in ACCOUNTINGS})
    return got


def scored_rows(root, refs: pd.DataFrame, chosen_settings: dict, seeds: int, tunings: Sequence = TUNINGS,
                experiment: str = SCORE) -> list[tuple[dict, dict]]:
    """(labels, config) of every tuned setting on every cell of ``refs`` and scored seed 0..seeds-1."""
    cells = sorted(set(refs["cell"]))
    every = configs_of(experiment, {(f, a): (chosen_settings[(f, a)], cells) for f, a in tunings}, single_duration(refs),
                       root)
    rows = []
    for f, a in tunings:
        for cell, base in every[(f, a)].items():
            rows += [({"family": f, "tuned_under": a, "cell": cell, "seed": s, "role": "scored"}, dict(base, seed=s))
                     for s in range(seeds)]
    return rows


def run(root, out, seeds: int = SEEDS, n_jobs: Optional[int] = None, tunings: Sequence = TUNINGS,
        specialists: bool = True) -> dict:
    """Every chosen setting on every cell and scored seed, the missing best fixed P1 runs and, with
    ``specialists``, the specialists (``specialist.scored_rows``). Complete runs are skipped."""
    from forage import runs

    start = time.perf_counter()
    fixed, refs = objective.adaptation_fixed(root)
    rows = (scored_rows(root, refs, settings(out, tunings), seeds, tunings)
            + objective.oracle_rows(root, refs, fixed, seeds))
    if specialists:
        rows += specialist.scored_rows(root, out, refs, seeds)
    done = runs.execute([from_dict(d) for _, d in rows], n_jobs=cli.jobs(n_jobs))
    counts = pd.Series([o.status for o in done]).value_counts().to_dict()
    counts["seconds"] = round(time.perf_counter() - start, 1)
    return counts


def table(root, out, seeds: int = SEEDS, seed: int = 0, tunings: Sequence = TUNINGS,
          adaptation: Optional[tuple] = None) -> pd.DataFrame:
    """generalist.parquet: per family, accounting and cell, the share of the gap (``objective``) of the
    generalist's mean net' with its interval (ratio of means, run bootstrap), the raw energies, the
    training flag (a cell of the family's tuning), ``gap_positive``, and two comparisons in net energy:
    against the fixed generalist (``vs_fixed``) and against the cell's best fixed P1 (``vs_oracle``),
    each a difference of means with its interval, Mann-Whitney p, Holm across the cells, verdict.
    ``adaptation``: ``objective.adaptation_fixed(root)`` if the caller has read it already."""
    fixed, refs = adaptation or objective.adaptation_fixed(root)
    duration = single_duration(refs)
    gen = objective.readouts(root, objective.with_ids(scored_rows(root, refs, settings(out, tunings), seeds, tunings)),
                             SCORE)
    oracle = objective.oracle(root, fixed, refs, seeds)
    train = {f"{f}-{a}": set(pd.read_parquet(tune_dir(out) / f"{f}-{a}" / "trials.parquet", columns=["cell"])["cell"])
             for f, a in tunings}
    rng = np.random.default_rng(np.random.SeedSequence([seed, 29]))
    rows = []
    for acc in ACCOUNTINGS:
        for f in FAMILIES:
            tuned = THRESHOLD_ACCOUNTING if f in THRESHOLDS else acc
            if (f, tuned) not in tunings:
                continue
            for _, r in refs[refs["accounting"] == acc].iterrows():
                cell = r["cell"]
                x = gen[(gen["family"] == f) & (gen["tuned_under"] == tuned) & (gen["cell"] == cell)]
                g = gen[(gen["family"] == "fixed") & (gen["tuned_under"] == acc) & (gen["cell"] == cell)]
                o = oracle[(oracle["accounting"] == acc) & (oracle["cell"] == cell)]
                if x.empty or o.empty:
                    raise MissingData(f"cell {cell!r}, {f} under {acc}: no scored runs; run: python -m pipelines.changing run")
                nx, ng, no = (objective.net(d, acc) for d in (x, g, o))
                row = {"family": f, "accounting": acc, "tuned_under": tuned, **{k: r[k] for k in objective.CELL},
                       "cell": cell, "training": cell in train[f"{f}-{tuned}"], "best_p1": r["best_p1"],
                       "reference_selection": r["reference"], "runs": len(x), "net_energy": nx.mean(),
                       "energy": objective.energy(x, acc, r["n_robots"], duration).mean(),
                       "net_energy_oracle": no.mean(), "energy_oracle": objective.energy(o, acc, r["n_robots"], duration).mean(),
                       "net_energy_fixed": ng.mean() if len(ng) else np.nan}
                row["gap_positive"] = bool(r["gap_positive"] and no.mean() > 0)
                s = objective.compare(nx, no, rng, "ratio") if row["gap_positive"] else {}
                row.update(share=s.get("estimate", np.nan), share_low=s.get("low", np.nan), share_high=s.get("high", np.nan))
                for name, other in (("vs_fixed", ng if f != "fixed" else []), ("vs_oracle", no)):
                    c = objective.compare(nx, other, rng)
                    row.update({f"{name}_difference": c["estimate"], f"{name}_low": c["low"], f"{name}_high": c["high"],
                                f"{name}_p": c["p"]})
                rows.append(row)
    out_ = pd.DataFrame(rows)
    for name in ("vs_fixed", "vs_oracle"):
        out_ = objective.verdicts(out_, name, ["family", "accounting"])
    return out_


def tuning_summary(out, gen: pd.DataFrame, tunings: Sequence = TUNINGS) -> pd.DataFrame:
    """tuning.parquet: per tuning, the chosen trial, its tuning and held-out scores (the tuner's share,
    over the training cells), the optimism, the trials failed, and the scored mean share over its
    training cells and over the held-out cells (gap > 0 only): does the setting generalise?"""
    rows = []
    for f, a in tunings:
        t = pd.read_parquet(tune_dir(out) / f"{f}-{a}" / "trials.parquet")
        c = t[t["chosen"]]
        tuning = c.loc[c["role"] == "tuning", "score"]
        held = c.loc[c["role"] == "held_out", "score"]
        per = t[(t["role"] == "tuning") & (t["trial"] >= 0)].drop_duplicates("trial")
        g = gen[(gen["family"] == f) & (gen["accounting"] == a) & gen["gap_positive"]]
        rows.append({"tuning": f"{f}-{a}", "family": f, "accounting": a, "chosen_trial": int(c["trial"].iat[0]),
                     "trials": len(per), "failed": int((per["state"] == "failed").sum()),
                     "tuning_score": float(tuning.iat[0]) if len(tuning) else np.nan,
                     "held_out_score": float(held.iat[0]) if len(held) else np.nan,
                     "scored_training_share": g.loc[g["training"], "share"].mean(),
                     "scored_held_out_share": g.loc[~g["training"], "share"].mean(),
                     "held_out_cells": int((~g["training"]).sum())})
    out_ = pd.DataFrame(rows)
    out_["optimism"] = out_["tuning_score"] - out_["held_out_score"]
    return out_


def draw_tunings(out, folders: Sequence[Path]) -> dict:
    """Each tuning's best_value.png (``pipelines.studies.tuning.draw``, what ``python -m pipelines.tuning
    <folder>`` draws), in this process: a process per figure cost about 2.5 s of imports each."""
    return {f"best_value_{Path(folder).name}": tuning_figure.draw(Path(folder)) for folder in folders}


def analyse(root, out, seeds: int = SEEDS, seed: int = 0, tunings: Sequence = TUNINGS, specialists: bool = True) -> dict:
    """generalist.parquet, tuning.parquet, generalist_map.png, each tuning's best_value.png,
    specialist.parquet and adaptation_extension.md in ``<out>/changing/``."""
    d = Path(out) / "changing"
    start = time.perf_counter()
    adaptation = objective.adaptation_fixed(root)       # read once for both tables
    gen = table(root, out, seeds, seed, tunings, adaptation)
    tun = tuning_summary(out, gen, tunings)
    written = {"generalist": files.write_parquet(gen, d / "generalist.parquet"),
               "tuning": files.write_parquet(tun, d / "tuning.parquet"),
               "generalist_map": extension.plot_map(gen, d / "generalist_map.png")}
    folders = [tune_dir(out) / f"{f}-{a}" for f, a in tunings]
    spec = None
    if specialists:
        spec = specialist.table(root, out, seeds, seed, adaptation)
        written["specialist"] = files.write_parquet(spec, d / "specialist.parquet")
        folders += specialist.folders(out)
    written.update(draw_tunings(out, folders))
    written["extension"] = files.write_text(d / "adaptation_extension.md", extension.markdown(gen, tun, spec))
    log.info("changing: generalist and specialists analysed into %s in %.1f s", d, time.perf_counter() - start)
    return written
