"""The "store at scale" section of ``make bench`` (bench/bench.py): the results store with
10,000 short runs.

One store of ``SEEDS`` x 4 cells = 10,000 short Set I runs is written through the CLI, as a
user writes one (``python -m forage +experiment=set1 timing.duration=5 timing.search_time=2 -m
'seed=range(2500)' robot.speed=0.1,0.2 algorithm.leave.delta=0.0003,0.001``; forage's launcher
plans the batches, its default ``max_batch`` and every core), and a second one with half of its
cells (``algorithm.leave.delta=0.0003`` only: 5,000 runs, the same configs as two of the four
cells), both in a temporary directory. Measured, each in its own interpreter:

* files per run of the 10,000-run store (visible Parquet files of every table / runs), and the
  runs per batch the launcher made (rows of each batch's runs file, the manifest); the sweep's
  wall time and robot-steps per second beside the reference on the same models (bench/reference.py,
  seeds 0-2 of each of the four cells, scaled per robot-step);
* write time per run: ``B`` = 200 runs simulated with one ``forage.trial.run`` call, their tables
  built with ``forage.records.tables`` (timed on its own), then only the calls to
  ``store.write_batch`` timed, at 100 and at 200 runs a batch, against the same runs written one
  batch per run (``store.write_run``) and against plain ``pyarrow.parquet.write_table`` of the
  same rows (one file per table, no hashes, checksums or fsync); modes alternated, best of
  ``repeat``, each into a fresh folder next to the stores;
* ``store.read(root, table, filters=[("experiment", "==", "set1")])`` of ``robots`` and
  ``events`` in a fresh interpreter (the reading module imported first, not timed): the first
  read (it runs the integrity checks of the manifest and the files) and a second read in the
  same process, against ``pyarrow.parquet.read_table(f).to_pandas()`` of one file holding
  exactly the rows read (written by the reading child, read in a fresh interpreter too, best of
  ``repeat``); one interpreter per store read, a second one (the better kept) only when the
  first is within 2x of the goal, where the noise of a shared machine could change the verdict
  (a store read far from its goal costs seconds); ``robots`` of the half store as well, to show
  how the read scales with the store;
* peak RSS of an analysis of the half store and of the full one: ``pipelines.base.load.cell_list``
  (the cells of the experiment, only the runs table read), then for each cell ``Cell.load()``
  (its runs' four tables: one cell in memory at a time, the reading path of
  ``pipelines.studies.regime.table.table``, which itself needs the regime experiments' design) and
  ``pipelines.analyses.allocation.summarise`` of P1 (bimodality coefficient, dip test with jitters);
  the ratio of the two peaks, and of the two peaks above the RSS after the imports;
* when the read or the write misses its goal, a cProfile of it (top entries by own time and
  by cumulative time) in bench.json and on screen.

Store figures are ratios to one file (reads) or to the per-run write (writes); ms per run is
also given, since the write's goal is in ms.
"""
from __future__ import annotations

import math
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

EXPERIMENT = "set1"
SHORT = ("timing.duration=5", "timing.search_time=2")
SPEEDS = ("0.1", "0.2")
DELTAS = ("0.0003", "0.001")     # the full store; the half store has the first only
SEEDS, QUICK_SEEDS, SMOKE_SEEDS = 2500, 250, 5   # runs = seeds x 2 speeds x (1 or 2) deltas
WRITE_RUNS, WRITE_BATCHES = 200, (100, 200)
PROFILE_TOP = 12
READ_GOAL = 3.0   # store.read of robots / one file (TARGETS)

# (value key, comparison, target, label) as bench.TARGETS
TARGETS = [
    ("store_files_per_run", "<=", 0.05, "store: files per run (CLI sweep)"),
    ("store_write_ms_per_run", "<=", 2.0, "store: write_batch ms/run, >=100 a batch"),
    ("store_read_robots_vs_one_file", "<=", READ_GOAL, "store: read robots (first) / one file"),
    ("store_rss_all_vs_half_cells", "<=", 1.5, "store: analysis peak RSS, all / half cells"),
]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _sweep_args(seeds: int, deltas) -> tuple:
    return (f"+experiment={EXPERIMENT}", *SHORT, "-m", f"seed=range({seeds})", f"robot.speed={','.join(SPEEDS)}",
            f"algorithm.leave.delta={','.join(deltas)}")


def _profile(fn, top: int = PROFILE_TOP) -> dict:
    """The top entries of a cProfile of ``fn()``, by own time and by cumulative time."""
    import cProfile
    import io
    import pstats

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.runcall(fn)
    wall = time.perf_counter() - t0
    out = {"wall_s_profiled": wall}
    for key in ("tottime", "cumulative"):
        buf = io.StringIO()
        st = pstats.Stats(prof, stream=buf)
        st.sort_stats(key)
        rows = []
        for func in st.fcn_list[:top]:
            cc, nc, tt, ct, _ = st.stats[func]
            where = f"{Path(func[0]).name}:{func[1]}({func[2]})" if func[0] != "~" else func[2]
            rows.append({"function": where, "calls": nc, "tottime_s": round(tt, 4), "cumtime_s": round(ct, 4)})
        out[key] = rows
    return out


# ---------------------------------------------------------------------------------------------
# Child side: one measurement in this interpreter (run by bench.py --child), a dict back.


def child_store_write(spec: dict) -> dict:
    """ms per run spent in ``store.write_batch`` at each batch size, in ``write_run`` one run a
    batch, and in plain ``pq.write_table`` of the same rows; ``records.tables`` timed on its own."""
    import copy

    import pyarrow as pa
    import pyarrow.parquet as pq
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from forage import composition
    from forage import provenance, records, runs, store, trial
    from forage.config import config_hash, from_dict, model_dict
    from forage.model import Model

    composition.register()   # the schema and the launcher plugin

    n = spec["runs"]
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        composed = compose("config", overrides=list(spec["overrides"]))
    base = OmegaConf.to_container(composed, resolve=True)
    base.pop("hydra", None)
    cfgs = []
    for seed in range(n):
        d = copy.deepcopy(base)
        d["seed"] = seed
        cfgs.append(from_dict(d))
    model = Model.from_config(cfgs[0])
    t0 = time.perf_counter()
    recs = trial.run(model, [c.seed for c in cfgs])
    sim_s = time.perf_counter() - t0
    prov = provenance.collect()
    rids = [config_hash(c) for c in cfgs]
    t0 = time.perf_counter()
    built = [store.Run(c.experiment, rid, records.tables(c, model, r, rid, sim_s / n, prov),
                       dict(prov, config=model_dict(c), config_hash=rid)) for c, r, rid in zip(cfgs, recs, rids)]
    tables_s = time.perf_counter() - t0

    def plain(root: Path) -> None:
        """The same rows as one plain Parquet file per table (no hashes, page checksums, fsync),
        with the OPTIONAL columns (store.OPTIONAL) only if the runs supply them, as write_batch."""
        root.mkdir(parents=True)
        for t in store.TABLES:
            absent = {c for c in store.OPTIONAL.get(t, ()) if not any(c in r.tables[t] for r in built)}
            schema = pa.schema([f for f in store.SCHEMAS[t] if f.name not in absent])
            parts = [pa.Table.from_pydict({k: r.tables[t][k] for k in schema.names}, schema=schema) for r in built]
            pq.write_table(pa.concat_tables(parts), root / f"{t}.parquet")

    modes = {f"batch_{b}": (lambda root, b=b: [store.write_batch(root, built[i:i + b]) for i in range(0, n, b)])
             for b in spec["batches"]}
    modes["per_run"] = lambda root: [store.write_run(root, r.experiment, r.run_id, r.tables, r.provenance) for r in built]
    modes["plain_parquet"] = plain
    tmp = Path(tempfile.mkdtemp(prefix="forage-bench-write-", dir=spec.get("dir")))
    best = {m: math.inf for m in modes}
    files = {}
    try:
        for rep in range(spec["repeat"]):
            for m, fn in modes.items():   # alternated: each mode sees the same load
                root = tmp / f"{m}-{rep}"
                t0 = time.perf_counter()
                fn(root)
                best[m] = min(best[m], time.perf_counter() - t0)
                files[m] = sum(1 for _ in root.rglob("*.parquet"))
                shutil.rmtree(root)
        prof = None
        if spec.get("profile"):
            b = max(spec["batches"])
            prof = _profile(lambda: store.write_batch(tmp / "profile", built[:b]))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rows = {t: int(sum(len(next(iter(r.tables[t].values()))) for r in built)) for t in store.TABLES}
    out = {"runs": n, "rows": rows, "simulate_s": sim_s, "tables_ms_per_run": tables_s / n * 1e3,
           "ms_per_run": {m: s / n * 1e3 for m, s in best.items()}, "files": files, "dir": str(tmp.parent),
           "rss_mb": _rss_mb()}
    if prof is not None:
        out["profile"] = prof
    return out


def child_store_read(spec: dict) -> dict:
    """``store.read`` of one table of one experiment, twice in this fresh interpreter; the rows of
    the first read written to ``spec["one_file"]`` afterwards (if given and absent)."""
    t0 = time.perf_counter()
    import pyarrow as pa
    import pyarrow.parquet as pq

    from forage import store
    import forage.store.reading  # noqa: F401  pyarrow.dataset and pandas: imported, not timed
    import_s = time.perf_counter() - t0
    filters = [("experiment", "==", spec["experiment"])]
    reads = []

    def once():
        t = time.perf_counter()
        d = store.read(spec["root"], spec["table"], filters=filters)
        reads.append(time.perf_counter() - t)
        return d

    if spec.get("profile"):   # the first read only, under cProfile
        got = []
        prof = _profile(lambda: got.append(once()))
        return {"table": spec["table"], "profile": prof, "runs": int(got[0]["run_id"].nunique()), "rss_mb": _rss_mb()}
    df = once()
    once()
    out = {"table": spec["table"], "import_s": import_s, "first_s": reads[0], "second_s": reads[1], "rows": len(df),
           "runs": int(df["run_id"].nunique()), "columns": len(df.columns), "rss_mb": _rss_mb()}
    one = spec.get("one_file")
    if one and not Path(one).exists():
        tmp = Path(one).with_suffix(".tmp")
        pq.write_table(pa.Table.from_pandas(df, preserve_index=False), tmp)
        tmp.replace(one)
    return out


def child_one_file(spec: dict) -> dict:
    """``pq.read_table(f).to_pandas()`` twice in this fresh interpreter (imports not timed)."""
    import pandas  # noqa: F401
    import pyarrow.parquet as pq

    reads = []
    for _ in range(2):
        t0 = time.perf_counter()
        df = pq.read_table(spec["path"]).to_pandas()
        reads.append(time.perf_counter() - t0)
    return {"first_s": reads[0], "second_s": reads[1], "rows": len(df), "bytes": Path(spec["path"]).stat().st_size,
            "rss_mb": _rss_mb()}


def child_store_analysis(spec: dict) -> dict:
    """A per-cell analysis of one experiment: ``pipelines.base.load.cell_list``, then per cell
    ``Cell.load()`` and ``pipelines.analyses.allocation.summarise`` of P1; peak RSS of this process."""
    t0 = time.perf_counter()
    import numpy as np

    from pipelines.analyses import allocation
    from pipelines.base import load
    rss_import = _rss_mb()
    import_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    cells = load.cell_list(spec["root"], spec["experiment"])
    list_s = time.perf_counter() - t0
    rss_list = _rss_mb()
    rows = []
    for i, cell in enumerate(cells):
        t1 = time.perf_counter()
        exp = cell.load()
        t2 = time.perf_counter()
        s = allocation.summarise(exp, "p1", np.random.default_rng(i))
        rows.append({"runs": exp.n_runs, "robots": len(exp.robots), "events": len(exp.events),
                     "trajectories": len(exp.trajectories), "objects": len(exp.objects), "load_s": t2 - t1,
                     "summarise_s": time.perf_counter() - t2, "p1_bimodality": s["bimodality_coefficient"],
                     "p1_dip_p": s["dip_pvalue"], "rss_mb": _rss_mb()})
        del exp
    return {"cells": len(cells), "runs": int(sum(r["runs"] for r in rows)), "import_s": import_s,
            "cell_list_s": list_s, "wall_s": time.perf_counter() - t0, "per_cell": rows,
            "rss_after_import_mb": rss_import, "rss_after_cell_list_mb": rss_list, "rss_mb": _rss_mb()}


CHILDREN = {"store_write": child_store_write, "store_read": child_store_read, "one_file": child_one_file,
            "store_analysis": child_store_analysis}


# ---------------------------------------------------------------------------------------------
# Parent side


def store_files(root: Path) -> dict:
    """Files, runs, batches and runs per batch of a store (from the runs files' footers)."""
    import pyarrow.parquet as pq

    visible = [f for f in root.rglob("*.parquet") if not f.name.startswith((".", "_"))]
    per_table: dict = {}
    for f in visible:
        per_table[f.relative_to(root).parts[0]] = per_table.get(f.relative_to(root).parts[0], 0) + 1
    runs_files = sorted(f for f in visible if f.relative_to(root).parts[0] == "runs")
    per_batch, steps = [], 0
    for f in runs_files:
        t = pq.read_table(f, columns=["n_steps", "n_robots"])
        per_batch.append(t.num_rows)
        steps += int(sum(s * r for s, r in zip(t.column("n_steps").to_pylist(), t.column("n_robots").to_pylist())))
    n = sum(per_batch)
    return {"files": len(visible), "files_by_table": per_table, "runs": n, "batches": len(per_batch),
            "runs_per_batch": {"min": min(per_batch, default=0), "max": max(per_batch, default=0),
                               "mean": n / len(per_batch) if per_batch else 0.0},
            "files_per_run": len(visible) / n if n else math.inf, "robot_steps": steps,
            "bytes": int(sum(f.stat().st_size for f in visible))}


def _write_store(timed_command, root: Path, args: tuple, runs_expected: int) -> dict:
    wall, cpu, rss = timed_command(["forage", *args, f"store.root={root}"], root.parent)
    got = store_files(root)
    if got["runs"] != runs_expected:
        raise RuntimeError(f"{got['runs']} runs in the store, {runs_expected} expected")
    return dict(got, wall_s=wall, cpu_s_waited=cpu, rss_mb=rss, rate=got["robot_steps"] / wall,
                command="python -m forage " + " ".join(args + ("store.root=<tmp>",)))


def _attempt(fn):
    try:
        return fn()
    except RuntimeError as e:
        return {"error": str(e)}


def _best(child, spec: dict, repeat: int, key: str = "first_s") -> dict:
    """The run of ``spec`` with the lowest ``key`` of ``repeat`` fresh interpreters, with all of them."""
    got = [child(spec) for _ in range(repeat)]
    best = min(got, key=lambda r: r[key])
    return dict(best, repeats={k: [r[k] for r in got] for k in ("first_s", "second_s") if k in best})


def _say(line: str) -> None:
    print(line, flush=True)


def measure(child, timed_command, repeat: int = 3, quick: bool = False, smoke: bool = False) -> dict:
    """The section: every measurement of the module docstring; a failed one is ``{"error": ...}``
    and its name is in ``failed``. ``child(spec)`` runs a child measurement in a fresh
    interpreter (bench._child), ``timed_command`` a command (bench.timed_command)."""
    seeds = SMOKE_SEEDS if smoke else QUICK_SEEDS if quick else SEEDS
    n_full, n_half = seeds * len(SPEEDS) * len(DELTAS), seeds * len(SPEEDS)
    tmp = Path(tempfile.mkdtemp(prefix="forage-bench-store-"))
    out: dict = {"seeds": seeds, "cells": {"full": len(SPEEDS) * len(DELTAS), "half": len(SPEEDS)}}
    t_start = time.perf_counter()
    try:
        full, half = tmp / "full" / "store", tmp / "half" / "store"
        full.parent.mkdir()
        half.parent.mkdir()
        out["cli_full"] = _attempt(lambda: _write_store(timed_command, full, _sweep_args(seeds, DELTAS), n_full))
        ref_jobs = [{"overrides": [f"+experiment={EXPERIMENT}", *SHORT, f"robot.speed={s}", f"algorithm.leave.delta={d}"],
                     "seeds": [0, 1, 2]} for s in SPEEDS for d in DELTAS]
        out["reference"] = _attempt(lambda: child({"kind": "trial", "jobs": ref_jobs, "reference": True}))
        c = out["cli_full"]
        if "error" not in c:
            vs = f", {c['rate'] / out['reference']['rate']:.1f}x ref" if "error" not in out["reference"] else ""
            _say(f"  {'store cli x' + str(c['runs']):16s} {c['wall_s']:.1f} s wall, {c['rss_mb']:.0f} MB; "
                 f"{c['batches']} batches of {c['runs_per_batch']['min']}-{c['runs_per_batch']['max']} runs, "
                 f"{c['files']} files: {c['files_per_run']:.3f} files/run; {c['rate'] / 1e6:.3f} M robot-steps/s{vs}")
        out["cli_half"] = _attempt(lambda: _write_store(timed_command, half, _sweep_args(seeds, DELTAS[:1]), n_half))

        w = {"kind": "store_write", "runs": 20 if smoke else WRITE_RUNS, "batches": [10, 20] if smoke else list(WRITE_BATCHES),
             "repeat": repeat,
             "overrides": [f"+experiment={EXPERIMENT}", *SHORT], "dir": str(tmp)}
        out["write"] = _attempt(lambda: child(w))
        if "error" not in out["write"]:
            ms = out["write"]["ms_per_run"]
            big = max(w["batches"])
            cells = ", ".join(f"{k.replace('_', ' ')} {v:.2f}" for k, v in ms.items())
            _say(f"  {'store write':16s} ms/run: {cells} (records.tables {out['write']['tables_ms_per_run']:.2f}); "
                 f"per run / batch of {big}: {ms['per_run'] / ms[f'batch_{big}']:.1f}x, "
                 f"batch of {big} / plain parquet: {ms[f'batch_{big}'] / ms['plain_parquet']:.2f}x")
            if (_write_ms(out["write"]) or 0.0) > 2.0:
                out["write_profile"] = _attempt(lambda: child(dict(w, repeat=1, profile=True)).get("profile"))

        out["read"] = {}
        reads = [("full", full, t, out["cli_full"]) for t in ("robots", "events")] + \
            [("half", half, "robots", out["cli_half"])]
        if smoke:   # one read of each kind of child
            reads = reads[:1]
        for which, root, table, made in reads:
            name = f"{table}_{which}"
            if "error" in made:
                out["read"][name] = {"error": f"no {which} store"}
                continue
            one = tmp / f"one_{name}.parquet"
            spec = {"kind": "store_read", "root": str(root), "table": table, "experiment": EXPERIMENT, "one_file": str(one)}

            def run_read(spec=spec, one=one, which=which):
                # One fresh interpreter each; repeated (best of 2) only within 2x of the goal,
                # where the noise of a shared machine could change the verdict.
                r = _best(child, spec, 1)
                r["one_file"] = _best(child, {"kind": "one_file", "path": str(one)}, repeat)
                if which == "full" and repeat > 1 and r["first_s"] / r["one_file"]["first_s"] <= 2 * READ_GOAL:
                    again = _best(child, spec, 1)
                    if again["first_s"] < r["first_s"]:
                        again["repeats"] = {k: r["repeats"][k] + again["repeats"][k] for k in r["repeats"]}
                        r = dict(again, one_file=r["one_file"])
                    else:
                        r["repeats"] = {k: r["repeats"][k] + again["repeats"][k] for k in r["repeats"]}
                r["first_vs_one_file"] = r["first_s"] / r["one_file"]["first_s"]
                r["second_vs_one_file"] = r["second_s"] / r["one_file"]["second_s"]
                r["ms_per_run_first"] = r["first_s"] / r["runs"] * 1e3
                return r

            r = out["read"][name] = _attempt(run_read)
            if "error" not in r:
                _say(f"  {'store read ' + table:16s} {which} store, {r['runs']} runs, {r['rows']} rows: first "
                     f"{r['first_s']:.3f} s, second {r['second_s']:.3f} s; one file {r['one_file']['first_s']:.3f} / "
                     f"{r['one_file']['second_s']:.3f} s: {r['first_vs_one_file']:.1f}x / {r['second_vs_one_file']:.1f}x "
                     f"one file ({r['ms_per_run_first']:.2f} ms a run, {r['rss_mb']:.0f} MB)")
        rb = out["read"].get("robots_full", {})
        if "error" not in rb and rb.get("first_vs_one_file", 0) > READ_GOAL:
            out["read_profile"] = _attempt(lambda: child({"kind": "store_read", "root": str(full), "table": "robots",
                                                         "experiment": EXPERIMENT, "profile": True}).get("profile"))

        out["analysis"] = {}
        for which, root, made in (("half", half, out["cli_half"]), ("full", full, out["cli_full"])):
            if "error" in made:
                out["analysis"][which] = {"error": f"no {which} store"}
                continue
            a = out["analysis"][which] = _attempt(lambda root=root: child({"kind": "store_analysis", "root": str(root),
                                                                           "experiment": EXPERIMENT}))
            if "error" not in a:
                loads = ", ".join(f"{p['load_s']:.1f}" for p in a["per_cell"])
                _say(f"  {'store analysis':16s} {which}: {a['cells']} cells, {a['runs']} runs: {a['wall_s']:.1f} s "
                     f"(cell_list {a['cell_list_s']:.1f} s, cell loads {loads} s), peak {a['rss_mb']:.0f} MB "
                     f"({a['rss_after_import_mb']:.0f} MB after the imports, "
                     f"{a['rss_after_cell_list_mb']:.0f} MB after cell_list)")
        h, f = out["analysis"].get("half", {}), out["analysis"].get("full", {})
        if "error" not in h and "error" not in f:
            out["analysis"]["rss_full_vs_half"] = f["rss_mb"] / h["rss_mb"]
            out["analysis"]["rss_above_imports_full_vs_half"] = \
                (f["rss_mb"] - f["rss_after_import_mb"]) / (h["rss_mb"] - h["rss_after_import_mb"])
            out["analysis"]["wall_full_vs_half"] = f["wall_s"] / h["wall_s"]
            _say(f"  {'store analysis':16s} all / half the cells: peak RSS {out['analysis']['rss_full_vs_half']:.2f}x "
                 f"({out['analysis']['rss_above_imports_full_vs_half']:.2f}x above the imports), wall "
                 f"{out['analysis']['wall_full_vs_half']:.2f}x")
        for key in ("write_profile", "read_profile"):
            if key in out and "error" not in out[key]:
                what = f"write_batch of {max(WRITE_BATCHES)} runs" if key == "write_profile" else \
                    f"first store.read of robots ({out['read']['robots_full']['runs']} runs)"
                _say(f"  cProfile of the {what}, {out[key]['wall_s_profiled']:.2f} s profiled; top by own time:")
                for row in out[key]["tottime"][:8]:
                    _say(f"    {row['tottime_s']:8.3f} s own {row['cumtime_s']:8.3f} s cum {row['calls']:>9d}  "
                         f"{row['function']}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out["wall_s"] = time.perf_counter() - t_start
    out["failed"] = _failed(out)
    return out


def _failed(out: dict, prefix: str = "") -> list:
    found = []
    for k, v in out.items():
        if isinstance(v, dict):
            found += [f"{prefix}{k}"] if "error" in v else _failed(v, f"{prefix}{k}.")
    return found


def _write_ms(w: dict):
    """The write goal's value: the slowest ms per run of the batches of at least 100 runs (None
    if none was timed, as in ``--smoke``)."""
    big = [v for k, v in w["ms_per_run"].items() if k.startswith("batch_") and int(k[len("batch_"):]) >= 100]
    return max(big) if big else None


def values(out: dict) -> dict:
    """The value of each of TARGETS (None: its measurement failed)."""
    c, w = out.get("cli_full", {}), out.get("write", {})
    rb, a = out.get("read", {}).get("robots_full", {}), out.get("analysis", {})
    return {
        "store_files_per_run": None if "error" in c else c.get("files_per_run"),
        "store_write_ms_per_run": None if "error" in w or "ms_per_run" not in w else _write_ms(w),
        "store_read_robots_vs_one_file": None if "error" in rb else rb.get("first_vs_one_file"),
        "store_rss_all_vs_half_cells": a.get("rss_full_vs_half"),
    }


if __name__ == "__main__":
    print("run through bench/bench.py: python bench/bench.py --store-scale-only", file=sys.stderr)
    sys.exit(2)
