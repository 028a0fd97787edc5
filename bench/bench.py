"""Throughput benchmark of forage (``make bench``): a script, not a test.

These machines differ by up to 3x in speed from one session to the next, so every rate is
reported as a ratio to the per-robot Python reference (``bench/reference.py``, the same model
one robot at a time) measured in the same run, on the same model: the reference is timed on a
subset of the seeds (or of the sweep's configurations) and scaled per robot-step.

Prints a table and writes ``outputs/bench/bench.json``:

* robot-steps per second of ``forage.trial.run`` for N=15 robots at B=1, 20 and 1000 trials
  (Set II), at B=20 of Set I and of Set I with ``algorithm=threshold`` (step response, learnt
  thresholds; docs/model.md sec. 6), each beside the reference on the same model, and for
  N=1000 and N=10000 robots in one arena (side and nest radius scaled by sqrt(N/15), objects
  at the paper's density, 65 on 3 m x 3 m), beside the reference's rate at N=15 (the reference is O(N^2) in robots);
* the Set II sweep of 20 seeds through the CLI (``python -m forage +experiment=set2 -m
  'seed=range(20)'``: a fresh interpreter, imports and writes included, into a temporary store)
  and the mixed sweep of 600 runs (``+experiment=set1 -m 'seed=range(100)'
  robot.speed=0.1,0.2,0.3 algorithm.leave.delta=0.0003,0.001``), as wall time, robot-steps per
  second and ratio to the reference (timed on one seed of each of the six configurations);
* the reproduction (both sweeps and the figure pipelines, as ``make reproduce``) unless
  ``--no-reproduce``;
* the neighbour search: dense against grid query time by trial size, and a full robot-contact
  query at N=1000 and N=10000 with forage's grid against ``scipy.spatial.cKDTree``
  (``query_pairs``, ``sparse_distance_matrix``, ``query_ball_point``, each with the exact
  squared-distance recheck, so every method gives the same answer; checked);
* the store at scale (bench/store_scale.py, unless ``--no-store-scale``): a store of 10,000
  short Set I runs in 4 cells written through the CLI, and one of half its cells; files per run,
  ms per run in ``store.write_batch`` at 100 and 200 runs a batch against one batch per run,
  ``store.read`` of robots and events (first and second read of a fresh interpreter) against
  reading the same rows from one Parquet file, and the peak RSS of a per-cell analysis
  (``pipelines.base.load.cell_list``, ``Cell.load``) of half the cells against all of them;
  ``--store-scale-only`` runs this section alone;
* peak resident memory (RSS) of every measurement;
* with ``--side-by-side PATH`` (alone: nothing else runs), the throughput cases with the forage
  of another checkout (a ``git worktree`` of an older commit) beside this one's, alternated
  (old, new, reference, ...), each as a ratio to this checkout's reference timed in the same
  run; the other checkout's reference is timed too (how much the reference itself changed).

The goals are printed beside the figures as targets, met or NOT MET; they are not assertions.
Every measurement runs in its own interpreter (so its peak RSS is its own) and is repeated
``--repeat`` times; the best wall time is kept, since other work on a shared machine only ever
makes a run slower. CPU time is reported next to it, and the load average before and after. A
measurement that fails is reported as FAILED (with its error in bench.json) and the script
exits 1 after writing the rest.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
import store_scale  # noqa: E402  (bench/store_scale.py: the "store at scale" section)

SET2_SWEEP = ("+experiment=set2", "-m", "seed=range(20)")
# Set I under response thresholds on the nest's energy (docs/model.md sec. 6), the step response
# with learnt thresholds: the threshold algorithm's every per-step cost.
THRESHOLD = ("+experiment=set1", "algorithm=threshold", "algorithm.threshold.learn=true")
RATE = ("+experiment=set2", "supply=rate", "supply.rate=0.3")
def scheduled(duration: float) -> tuple:
    """Supply and group schedules changing at a third and two thirds of ``duration`` (at 300 s:
    100 s and 200 s), so that --quick's shorter runs keep every change inside the run."""
    a, b = round(duration / 3, 1), round(2 * duration / 3, 1)
    return (f"supply.schedule=[[0,0.3],[{a},0.05],[{b},0.3]]", f"swarm.schedule=[[0,10],[{a},15],[{b},6]]")
MIXED_SPEEDS, MIXED_DELTAS = ("0.1", "0.2", "0.3"), ("0.0003", "0.001")
SMOKE_CASES = ("n15_b1", "set1_b20", "threshold_b20", "n1000")   # --smoke's throughput cases (and n15_b20, short)
CELLS_DURATION = 20.0   # the 200-cell value sweep and its 200 seeds (issue 26): Set I, 20 s each
CONTACT_RADIUS = 0.08   # 2 robot radii + clearance (docs/model.md)

# Goals: the core-redesign issue (ratios to the reference, the mission's sweep) and issue 5
# (what is not a rate). (value key, comparison, target, label)
TARGETS = [
    ("mixed_vs_reference", ">=", 40.0, "mixed sweep (600 runs, CLI) / reference"),
    ("n15_b20_vs_reference", ">=", 10.0, "N=15, B=20 simulation / reference"),
    ("n15_b1000_vs_reference_per_core", ">=", 30.0, "N=15, B=1000 / reference, per core"),
    ("cli_set2_wall_s", "<=", 2.5, "Set II sweep (20 seeds, CLI) wall s"),
    ("cli_set2_vs_reference", ">=", 4.0, "Set II sweep (20 seeds, CLI) / reference"),
    ("cells_vs_seeds", "<=", 1.5, "200-cell value sweep / 200 seeds, CLI wall"),
    ("overhead_10000_s", "<=", 60.0, "10,000-cell sweep: compose+validate s"),
    ("overhead_growth", "<=", 1.5, "10,000-cell overhead per cell / 1,000's"),
    ("n10000_cost_vs_n15", "<=", 3.0, "N=10000 cost / N=15 B=1000 cost"),
    ("sim_set2_wall_s", "<=", 0.5, "Set II sweep, simulation alone s"),
    ("n10000_rss_mb", "<=", 2000.0, "N=10000 peak RSS MB"),
    ("reproduce_wall_s", "<=", 30.0, "reproduction wall s"),
    ("reproduce_rss_mb", "<=", 500.0, "reproduction peak RSS MB"),
] + store_scale.TARGETS   # the store at scale (issue: the store redesign)


# ---------------------------------------------------------------------------------------------
# Child side: one measurement in this interpreter, printed as JSON.


def _overrides(robots: int, duration: float) -> list[str]:
    """Set II (Tables V-IX); more robots: a larger arena at the same densities."""
    scale = math.sqrt(robots / 15)
    m = round(65 * robots / 15)
    return ["+experiment=set2", f"timing.duration={duration}", f"timing.search_time={min(25.0, duration)}",
            f"swarm.robots={robots}", f"arena.side={3.0 * scale}", f"arena.nest_radius={0.3 * scale}",
            f"swarm.objects=[{m * 30 // 65},{m - m * 30 // 65}]"]


def _model(overrides):
    """The Model the CLI would run for these overrides (composed by Hydra as the CLI does), from
    the conf/ of the checkout whose forage is imported: an editable install maps ``forage.conf``
    to the installed checkout's conf/ whichever forage comes first on the path (``--side-by-side``);
    an installed wheel has no checkout around it, and its own ``forage.conf``."""
    import copy

    from hydra import compose, initialize_config_dir, initialize_config_module
    from omegaconf import OmegaConf

    from forage import composition
    from forage.config import from_dict
    from forage.model import Model

    composition.register()   # the schema and the launcher plugin

    conf = Path(composition.__file__).resolve().parents[1] / "conf"
    init = (initialize_config_dir(version_base="1.3", config_dir=str(conf)) if (conf / "config.yaml").is_file()
            else initialize_config_module(version_base="1.3", config_module="forage.conf"))
    with init:
        cfg = compose("config", overrides=list(overrides))
    return Model.from_config(from_dict(copy.deepcopy(OmegaConf.to_container(cfg, resolve=True))))


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (worker processes, if any)."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def child_trial(spec: dict) -> dict:
    """forage's ``trial.run`` (or the reference) on each job: (overrides, seeds)."""
    import forage
    from forage import trial

    jobs = [(_model(j["overrides"]), list(j["seeds"])) for j in spec["jobs"]]
    if spec.get("reference"):
        sys.path.insert(0, str(Path(spec.get("checkout", REPO)) / "bench"))   # that checkout's reference
        import reference
        run = reference.run
    else:
        run = trial.run
    t0, c0 = time.perf_counter(), _cpu_s()
    delivered = 0
    for model, seeds in jobs:
        delivered += int(sum(sum(r.delivered) for r in run(model, seeds)))
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    steps = sum(m.n_steps * m.n_robots * len(s) for m, s in jobs)
    return {"robot_steps": steps, "wall_s": wall, "cpu_s": cpu, "rate": steps / wall, "cpu_rate": steps / cpu,
            "delivered": delivered, "rss_mb": _rss_mb(), "forage": str(Path(forage.__file__).parents[1])}


# Thresholds of neighbours.robot_path that force each robot path (where the path exists).
FORCE_PATH = {"pairs": {"DENSE_MAX_ROBOTS": 1 << 62, "ROBOT_ROWS_MIN": 1 << 62},
              "tree": {"DENSE_MAX_ROBOTS": 0, "TREE_MAX_ROBOTS": 1 << 62},
              "grid": {"DENSE_MAX_ROBOTS": 0, "TREE_MAX_ROBOTS": 0}}


def _robot_query(neighbours, path: str, B: int, N: int):
    """A full robot-contact query on one of ``neighbours.robot_search``'s paths, forced the way
    the tests force one (its thresholds): ``query(xy, active) -> other`` for every active robot;
    None if ``robot_search`` has no such path."""
    force = {k: v for k, v in FORCE_PATH[path].items() if hasattr(neighbours, k)}
    saved = {k: getattr(neighbours, k) for k in force}
    for k, v in force.items():
        setattr(neighbours, k, v)
    try:
        if neighbours.robot_path(B, N) != path:
            return None
        search = neighbours.robot_search(B, N, CONTACT_RADIUS, None)
    finally:
        for k, v in saved.items():
            setattr(neighbours, k, v)
    return lambda xy, active: search(xy, active, 0, None, None)


def child_threshold(spec: dict) -> dict:
    """Seconds per query robot of each path by trial size: robots dense (``pairs``), ``tree``
    and ``grid`` (those ``robot_search`` has), objects dense and grid."""
    import numpy as np

    from forage import neighbours

    rng = np.random.default_rng(0)
    out = {"robots": [], "objects": []}
    for n in spec["sizes"]:
        side = 3.0 * math.sqrt(n / 15)
        B = max(1, 4096 // n)
        xy = rng.uniform(-side / 2, side / 2, (2, B * n))
        active = rng.random(B * n) < 0.9
        row = {"n": n}
        for path, label in (("pairs", "dense"), ("tree", "tree"), ("grid", "grid")):
            query = _robot_query(neighbours, path, B, n)
            if query is None:
                continue
            best = math.inf
            for _ in range(5):
                t0 = time.perf_counter()
                query(xy, active)
                best = min(best, time.perf_counter() - t0)
            row[label] = best / (B * n)
        out["robots"].append(row)
        m = round(65 * n / 15)
        opos = rng.uniform(-side / 2, side / 2, (B, m, 2))
        on = np.ones((B, m), bool)
        q = rng.integers(0, B * n, B * n // 6)     # about the share the clearance queries
        row = {"n": m}
        for grid in (False, True):
            oc = neighbours.object_contacts(opos, on, 0.07, side / 2, cell=0.23, grid=grid)
            best = math.inf
            for _ in range(5):
                t0 = time.perf_counter()
                oc.query(xy[0, q], xy[1, q], q // n, np.full(q.size, -1))
                best = min(best, time.perf_counter() - t0)
            row["grid" if grid else "dense"] = best / max(1, q.size)
        out["objects"].append(row)
    return out


def _grid_contacts(neighbours, xy, active, radius: float):
    """The hand grid's robot-contact query of one trial: candidate pairs from
    ``neighbours.pairs_within`` (a ``GridIndex`` of cell ``radius``, exact squared distances),
    resolved by ``nearest_per_row`` (ties to the lower index). Until the tree replaced it this
    was ``neighbours.robot_contacts(method="grid")``, line for line."""
    import numpy as np

    out = np.full(xy.shape[1], -1, np.int64)
    ids = active.nonzero()[0]
    pts = np.stack([xy[0, ids], xy[1, ids]], axis=1)
    i, j, d2 = neighbours.pairs_within(pts, pts, radius)
    keep = i != j
    near = neighbours.nearest_per_row(i[keep], j[keep], d2[keep], ids.size)
    hit = near >= 0
    out[ids[hit]] = ids[near[hit]]
    return out


def _kdtree_contacts(neighbours, xy, active, radius: float, how: str):
    """The same query with candidates from a ``scipy.spatial.cKDTree`` of the active robots.

    The tree is queried a little beyond ``radius`` (its own distance arithmetic may round a
    pair at the edge either way), then every candidate is rechecked with forage's squared
    distance and resolved by ``nearest_per_row``, as on every path.
    """
    import itertools

    import numpy as np
    from scipy.spatial import cKDTree

    out = np.full(xy.shape[1], -1, np.int64)
    ids = active.nonzero()[0]
    pts = np.stack([xy[0, ids], xy[1, ids]], axis=1)
    tree = cKDTree(pts)
    reach = radius * (1 + 1e-9)
    if how == "query_pairs":
        pairs = tree.query_pairs(reach, output_type="ndarray")
        i, j = np.concatenate([pairs[:, 0], pairs[:, 1]]), np.concatenate([pairs[:, 1], pairs[:, 0]])
    elif how == "sparse_distance_matrix":
        m = tree.sparse_distance_matrix(tree, reach, output_type="ndarray")
        i, j = m["i"].astype(np.int64), m["j"].astype(np.int64)
    elif how == "query_ball_point":
        lists = tree.query_ball_point(pts, reach, return_sorted=False)
        counts = np.fromiter(map(len, lists), np.int64, len(lists))
        i = np.repeat(np.arange(len(lists)), counts)
        j = np.fromiter(itertools.chain.from_iterable(lists), np.int64, int(counts.sum()))
    else:
        raise ValueError(how)
    keep = i != j
    i, j = i[keep], j[keep]
    dx, dy = pts[i, 0] - pts[j, 0], pts[i, 1] - pts[j, 1]
    d2 = dx * dx
    d2 += dy * dy
    close = d2 < radius * radius
    near = neighbours.nearest_per_row(i[close], j[close], d2[close], ids.size)
    hit = near >= 0
    out[ids[hit]] = ids[near[hit]]
    return out


def child_contacts(spec: dict) -> dict:
    """A full robot-contact query (every active robot of one trial) at N robots: the hand grid
    against cKDTree (forage's ``tree`` path and three ways of asking scipy), best of ``repeat``
    calls each with the methods alternated, the build of the index included."""
    import numpy as np

    from forage import neighbours

    rng = np.random.default_rng(1)
    out = []
    for n in spec["sizes"]:
        side = 3.0 * math.sqrt(n / 15)
        xy = rng.uniform(-side / 2, side / 2, (2, n))
        active = rng.random(n) < 0.9
        methods = {"grid pairs_within": lambda: _grid_contacts(neighbours, xy, active, CONTACT_RADIUS)}
        for path in ("grid", "tree"):
            query = _robot_query(neighbours, path, 1, n)
            if query is not None:
                methods[f"forage {path} path"] = (lambda q=query: q(xy, active))
        for how in ("query_pairs", "sparse_distance_matrix", "query_ball_point"):
            methods[f"cKDTree {how}"] = (lambda h=how: _kdtree_contacts(neighbours, xy, active, CONTACT_RADIUS, h))
        want = _grid_contacts(neighbours, xy, active, CONTACT_RADIUS)
        row = {"n": n, "active": int(active.sum()), "robots_in_contact": int((want >= 0).sum()),
               "same_answer": {name: bool(np.array_equal(fn(), want)) for name, fn in methods.items()},
               "s": {name: math.inf for name in methods}}
        for _ in range(spec["repeat"]):        # the methods alternate: each sees the same load
            for name, fn in methods.items():
                t0 = time.perf_counter()
                fn()
                row["s"][name] = min(row["s"][name], time.perf_counter() - t0)
        grid = min(v for k, v in row["s"].items() if "grid" in k)
        tree = min(v for k, v in row["s"].items() if "grid" not in k)
        row["best_grid_s"], row["best_ckdtree_s"], row["ckdtree_over_grid"] = grid, tree, tree / grid
        out.append(row)
    return {"sizes": out}


def child_sweep_overhead(spec: dict) -> dict:
    """What a value sweep of ``cells`` cells costs before any robot moves, as the CLI spends it:
    Hydra's master config and the sweeper's job list (``BasicSweeper.split_arguments``), the
    launcher's composition of every job (``forage.launcher.compose_jobs``) and its validation
    (``from_dict``, ``Model.from_config``, run ids, ``runs.plan``); seconds of each and peak RSS."""
    from hydra import initialize_config_module
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    from forage import composition, launcher, runs
    from forage.config import config_hash, from_dict
    from forage.model import Model

    composition.register()   # the schema and the launcher plugin

    k = spec["cells"]
    task = ["+experiment=set1", "timing.duration=1", "timing.search_time=1",
            "robot.speed=" + ",".join(f"{0.1 + i * 1e-5:.5f}" for i in range(k))]
    rss0 = _rss_mb()
    out, t0 = {"cells": k}, time.perf_counter()
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", overrides=[*task, "hydra.mode=MULTIRUN"], run_mode=RunMode.MULTIRUN)
        jobs = [j for b in BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(task), None) for j in b]
        t1 = time.perf_counter()
        composed = launcher.compose_jobs(loader, master, jobs)
        t2 = time.perf_counter()
        cfgs = [from_dict(d) for d in composed]
        models = [Model.from_config(c) for c in cfgs]
        ids = {config_hash(c) for c in cfgs}
        runs.plan(models, 2)
        t3 = time.perf_counter()
    assert len(ids) == k, "every cell is its own run"
    out.update(master_and_jobs_s=t1 - t0, compose_s=t2 - t1, validate_s=t3 - t2, wall_s=t3 - t0,
               ms_per_cell=(t3 - t0) / k * 1e3, rss_mb=_rss_mb(), rss_before_mb=rss0)
    return out


def child_profile_cli(spec: dict) -> dict:
    """A cProfile of ``python -m forage *args`` in this interpreter (worker processes, if any,
    are not profiled): top entries by cumulative and own time, and the import time of forage."""
    t0 = time.perf_counter()
    import forage.__main__
    import_s = time.perf_counter() - t0
    sys.argv = ["forage", *spec["args"]]
    prof = store_scale._profile(forage.__main__.cli, top=spec.get("top", 25))
    return dict(prof, import_s=import_s, rss_mb=_rss_mb())


CHILDREN = {"sweep_overhead": child_sweep_overhead, "profile_cli": child_profile_cli,
            "trial": child_trial, "threshold": child_threshold, "contacts": child_contacts, **store_scale.CHILDREN}


def child_main(spec: dict) -> None:
    print(json.dumps(CHILDREN[spec["kind"]](spec)))


# ---------------------------------------------------------------------------------------------
# Parent side


def _child(spec: dict, checkout: Path | None = None) -> dict:
    """One measurement in a fresh interpreter; ``checkout``: with that checkout's forage (and
    reference) first on the path (``--side-by-side``), else forage as installed."""
    env = None
    if checkout is not None:
        spec, env = dict(spec, checkout=str(checkout)), dict(os.environ, PYTHONPATH=str(checkout))
    res = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True,
                         cwd=REPO, env=env)
    if res.returncode != 0:
        raise RuntimeError(res.stderr.strip()[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def best_of(jobs: dict, repeat: int) -> dict:
    """Run every job (name -> a callable returning a dict with ``wall_s``) ``repeat`` times,
    alternating between the jobs so that each sees the same machine load; per job the run with
    the best wall time, its ``repeats`` and the largest ``rss_mb``; ``{"error": ...}`` for a
    job that failed."""
    runs: dict = {name: [] for name in jobs}
    errors: dict = {}
    for _ in range(repeat):
        for name, fn in jobs.items():
            if name in errors:
                continue
            try:
                runs[name].append(fn())
            except RuntimeError as e:
                errors[name] = {"error": str(e)}
    out = {}
    for name, rs in runs.items():
        if name in errors:
            out[name] = errors[name]
            continue
        best = min(rs, key=lambda r: r["wall_s"])
        out[name] = dict(best, rss_mb=max(r["rss_mb"] for r in rs), repeats=[r["wall_s"] for r in rs])
    return out


def measure(spec: dict) -> dict:
    """One child measurement (no repeats), or ``{"error": ...}``."""
    try:
        return _child(spec)
    except RuntimeError as e:
        return {"error": str(e)}


def timed_command(cmd: list, cwd: Path) -> tuple[float, float, float]:
    """(wall seconds, CPU seconds, peak RSS MB) of a command run in a fresh interpreter. CPU and
    RSS cover the command and the processes it waits for: not workers forked by a forkserver
    (the launcher's pool), so CPU is a lower bound there."""
    wrapper = ("import resource, runpy, sys, time; t=time.perf_counter(); sys.argv=sys.argv[1:]; "
               "code=0\ntry:\n    runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)\n"
               "except SystemExit as e:\n    code=e.code or 0\n"
               "s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)\n"
               "print('BENCH', max(s.ru_maxrss, c.ru_maxrss), file=sys.stderr); sys.exit(code)")
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", wrapper, *cmd], cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {res.returncode}):\n{res.stderr[-3000:]}")
    rss = [int(line.split()[1]) for line in res.stderr.splitlines() if line.startswith("BENCH ")]
    cpu = (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
    return wall, cpu, rss[-1] / 1024


def _stored_robot_steps(root: Path) -> tuple[int, int]:
    """(runs, robot-steps) in the ``runs`` table of a store: what the command simulated."""
    import pyarrow.dataset as ds

    t = ds.dataset(root / "runs", format="parquet", partitioning="hive").to_table(columns=["n_steps", "n_robots"])
    steps, robots = t.column("n_steps").to_pylist(), t.column("n_robots").to_pylist()
    return len(steps), int(sum(s * r for s, r in zip(steps, robots)))


def cli_run(args: tuple, runs_expected: int) -> dict:
    """``python -m forage *args`` into a fresh temporary store: wall, CPU, RSS, robot-steps."""
    tmp = Path(tempfile.mkdtemp(prefix="forage-bench-"))
    try:
        wall, cpu, rss = timed_command(["forage", *args, f"store.root={tmp / 'store'}"], tmp)
        n, steps = _stored_robot_steps(tmp / "store")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if n != runs_expected:
        raise RuntimeError(f"{n} runs in the store, {runs_expected} expected")
    return {"wall_s": wall, "cpu_s_waited": cpu, "rss_mb": rss, "robot_steps": steps, "rate": steps / wall,
            "runs": runs_expected,
            "command": "python -m forage " + " ".join(args + ("store.root=<tmp>",))}


def measure_reproduce() -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="forage-bench-"))
    try:
        steps, rss, t0 = {}, 0.0, time.perf_counter()
        for exp in ("set1", "set2"):
            w, _, r = timed_command(["forage", f"+experiment={exp}", "-m", "seed=range(20)",
                                     f"store.root={tmp / 'store'}"], tmp)
            steps[exp], rss = w, max(rss, r)
        w, _, r = timed_command(["pipelines", "--store", str(tmp / "store"), "--out", str(tmp / "out")], tmp)
        steps["pipelines"], rss = w, max(rss, r)
        return {"wall_s": time.perf_counter() - t0, "steps_s": steps, "rss_mb": rss}
    except RuntimeError as e:
        return {"error": str(e)}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def throughput_cases(q: float = 1.0) -> dict:
    """name -> (robots, trials, overrides) of the ``trial.run`` rows; ``q`` scales durations
    (``--quick``). N=15 rows are timed beside the reference on the same model."""
    search = [f"timing.search_time={180.0 * q}"] if 180.0 * q < 15.0 else []   # Set I's 15 s (--smoke)
    return {
        "n15_b1": (15, 1, _overrides(15, 300.0 * q)),
        "n15_b20": (15, 20, _overrides(15, 300.0)),    # the mission's batch: Set II, seeds 0..19
        "n15_b1000": (15, 1000, _overrides(15, 60.0 * q)),
        "set1_b20": (15, 20, ["+experiment=set1", f"timing.duration={180.0 * q}", *search]),
        "threshold_b20": (15, 20, [*THRESHOLD, f"timing.duration={180.0 * q}", *search]),
        # supply=rate, then the same with supply and group schedules (docs/model.md sec. 7)
        "rate_b20": (15, 20, [*RATE, f"timing.duration={300.0 * q}", *search]),
        "scheduled_b20": (15, 20, [*RATE[:2], *scheduled(300.0 * q), f"timing.duration={300.0 * q}", *search]),
        "n1000": (1000, 1, _overrides(1000, 100.0 * q)),
        "n10000": (10000, 1, _overrides(10000, 40.0 * q)),
    }


def side_by_side(old: Path, repeat: int, q: float) -> dict:
    """Every throughput case with the forage (and conf/) of checkout ``old`` and with this one's,
    alternated with this checkout's reference (N=15: on the same model, 3 seeds; larger N: the
    reference of Set II at N=15) and ``old``'s. Per case: each side's best rate as a ratio to
    the reference, new / old of the best rates, and the median and range of new / old pair by
    pair (the runs of one alternation, seconds apart); a case ``old`` cannot run has no old side."""
    out: dict = {"old": str(old), "cases": {}}
    for name, (robots, batch, overrides) in throughput_cases(q).items():
        job = {"overrides": overrides, "seeds": list(range(batch))}
        jobs = {"old": lambda j=job: _child({"kind": "trial", "jobs": [j]}, old),
                "new": lambda j=job: _child({"kind": "trial", "jobs": [j]}, REPO)}
        if robots == 15:
            ref_job = dict(job, seeds=list(range(min(batch, 3))))
            jobs["reference"] = lambda j=ref_job: _child({"kind": "trial", "jobs": [j], "reference": True}, REPO)
            jobs["reference_old"] = lambda j=ref_job: _child({"kind": "trial", "jobs": [j], "reference": True}, old)
        r = best_of(jobs, repeat)
        ref = r.get("reference", out["cases"].get("n15_b20", {}).get("runs", {}).get("reference"))
        row = {"runs": r}
        for side in ("old", "new"):
            row[f"{side}_vs_reference"] = _ratio(r[side], ref)
        row["new_over_old"] = _ratio(r["new"], r["old"])
        if "error" not in r["old"] and "error" not in r["new"]:
            pairs = sorted(o / n for o, n in zip(r["old"]["repeats"], r["new"]["repeats"]))   # same robot-steps
            row["new_over_old_paired"] = statistics.median(pairs)
            row["paired_range"] = [pairs[0], pairs[-1]]
        if "reference_old" in r:
            row["reference_new_over_old"] = _ratio(r["reference"], r["reference_old"])
        out["cases"][name] = row
        cells = "  ".join(f"{k} {v:.2f}" if not isinstance(v, list) else f"({v[0]:.2f}-{v[1]:.2f})"
                          for k, v in row.items() if k != "runs" and v is not None)
        print(f"  {name:16s} {cells}" + ("" if row["old_vs_reference"] is not None else "  (the old code cannot run it)"),
              flush=True)
    return out


def _overhead(rows: dict) -> tuple:
    """(seconds of the largest size, its ms per cell / the smallest's) of the sweep overhead rows."""
    ok = sorted((int(k), r) for k, r in rows.items() if "error" not in r)
    if len(ok) < 2 or len(ok) < len(rows):
        return None, None
    return ok[-1][1]["wall_s"], ok[-1][1]["ms_per_cell"] / ok[0][1]["ms_per_cell"]


def _ratio(a, b, key: str = "rate"):
    if a is None or b is None or "error" in a or "error" in b:
        return None
    return a[key] / b[key]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "outputs" / "bench"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true",
                    help="short runs, one repeat, 10-seed mixed sweep, a 1,000-run store (a smoke run)")
    ap.add_argument("--smoke", action="store_true",
                    help="every section at its smallest (a few cases, tiny sweeps and stores): checks the bench "
                         "runs, in about 30 s (tests/test_bench_quick.py); its figures mean nothing")
    ap.add_argument("--no-reproduce", action="store_true")
    ap.add_argument("--no-store-scale", action="store_true", help="skip the store at scale (4-7 min on 2 cores)")
    ap.add_argument("--store-scale-only", action="store_true",
                    help="run only the store at scale (bench.json then holds only its results)")
    ap.add_argument("--side-by-side", metavar="PATH",
                    help="only time the trial.run rows with the forage of checkout PATH beside this one's "
                         "(e.g. git worktree add /tmp/old <commit>); writes side_by_side.json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child_main(json.loads(args.child))
        return 0
    args.quick = args.quick or args.smoke
    repeat = 1 if args.quick else args.repeat
    q = 0.02 if args.smoke else 0.1 if args.quick else 1.0
    if args.side_by_side:
        load0, t0 = os.getloadavg(), time.perf_counter()
        print(f"side by side with {args.side_by_side}, best of {repeat}, ratios of rates:", flush=True)
        doc = side_by_side(Path(args.side_by_side).resolve(), repeat, q)
        doc["load"] = [load0, os.getloadavg()]
        print(f"load average {load0[0]:.2f} before, {doc['load'][1][0]:.2f} after; "
              f"took {time.perf_counter() - t0:.0f} s", flush=True)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "side_by_side.json").write_text(json.dumps(doc, indent=2))
        failed = [k for k, row in doc["cases"].items() if "error" in row["runs"].get("new", {})]
        return 1 if failed else 0
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    results: dict = {}

    def show(name: str, r: dict, ref=None, extra: str = "") -> None:
        if "error" in r:
            print(f"  {name:16s} FAILED: {r['error'].strip().splitlines()[-1] if r['error'].strip() else '?'}", flush=True)
            return
        vs = f"{r['rate'] / ref['rate']:6.1f}x ref" if ref and "error" not in ref else " " * 10
        cpu = f"{r['cpu_s']:.2f} s cpu, " if "cpu_s" in r else ""
        print(f"  {name:16s} {r['rate'] / 1e6:7.3f} M robot-steps/s {vs}  ({r['wall_s']:.2f} s wall, "
              f"{cpu}{r['rss_mb']:.0f} MB{extra})", flush=True)

    core = not args.store_scale_only
    if core:
        # forage.trial.run, each N=15 case beside the reference on the same model (3 seeds at most),
        # forage and reference alternated.
        cases = throughput_cases(q)
        if args.smoke:
            cases = {k: v for k, v in cases.items() if k in SMOKE_CASES}
            cases["n15_b20"] = (15, 20, _overrides(15, 300.0 * q))
        for name, (robots, batch, overrides) in cases.items():
            job = {"overrides": overrides, "seeds": list(range(batch))}
            jobs = {name: lambda j=job: _child({"kind": "trial", "jobs": [j]})}
            if robots == 15:
                ref_job = dict(job, seeds=list(range(min(batch, 3))))
                jobs[f"reference_{name}"] = lambda j=ref_job: _child({"kind": "trial", "jobs": [j], "reference": True})
            results.update(best_of(jobs, repeat))
            show(name, results[name], results.get(f"reference_{name}", results.get("reference_n15_b20")),
                 "" if robots == 15 else "; vs the reference at N=15")
        ref15 = results["reference_n15_b20"]
        show("reference N=15", ref15, extra=", 3 seeds of Set II")
        if "error" not in results["threshold_b20"] and "error" not in results["set1_b20"]:
            print(f"  {'threshold/set1':16s} {results['threshold_b20']['rate'] / results['set1_b20']['rate']:7.3f} "
                  f"rate, B=20 (the same robot-steps: same N and duration)", flush=True)

        # Through the CLI: the mission's sweep and the mixed sweep, each alternated with the
        # reference on the same models (for the mixed sweep: seed 0 of each configuration).
        set2_sweep = (*SET2_SWEEP, "timing.duration=30") if args.smoke else SET2_SWEEP
        ref_set2 = {"overrides": ["+experiment=set2", *set2_sweep[3:]], "seeds": [0, 1, 2]}
        results.update(best_of({"cli_set2": lambda: cli_run(set2_sweep, 20),
                                "reference_cli_set2": lambda: _child({"kind": "trial", "jobs": [ref_set2], "reference": True})},
                               repeat))
        show("cli set2 x20", results["cli_set2"], results["reference_cli_set2"])
        n_mixed = 1 if args.smoke else 10 if args.quick else 100
        short_mixed = ("timing.duration=18",) if args.smoke else ()
        mixed = ("+experiment=set1", *short_mixed, "-m", f"seed=range({n_mixed})", f"robot.speed={','.join(MIXED_SPEEDS)}",
                 f"algorithm.leave.delta={','.join(MIXED_DELTAS)}")
        ref_jobs = [{"overrides": ["+experiment=set1", *short_mixed, f"robot.speed={s}", f"algorithm.leave.delta={d}"],
                     "seeds": [0]} for s in MIXED_SPEEDS for d in MIXED_DELTAS]
        n_runs = n_mixed * len(MIXED_SPEEDS) * len(MIXED_DELTAS)
        results.update(best_of({"mixed": lambda: cli_run(mixed, n_runs),
                                "reference_mixed": lambda: _child({"kind": "trial", "jobs": ref_jobs, "reference": True})},
                               min(repeat, 2)))
        show(f"cli mixed x{n_runs}", results["mixed"], results["reference_mixed"])
        show("reference mixed", results["reference_mixed"], extra=", seed 0 of each of the 6 configurations")

        # A value sweep of 200 cells beside the same number of runs as the seeds of one cell
        # (issue 26: a sweep's cost is its simulation), alternated.
        n_cells = 5 if args.smoke else 20 if args.quick else 200
        speeds = ",".join(f"{0.1 + i * 1e-4:.4f}" for i in range(n_cells))
        short = ("+experiment=set1", f"timing.duration={CELLS_DURATION}")
        results.update(best_of({"cells": lambda: cli_run((*short, "-m", f"robot.speed={speeds}"), n_cells),
                                "cells_seeds": lambda: cli_run((*short, "-m", f"seed=range({n_cells})"), n_cells)},
                               repeat))
        show(f"cells x{n_cells}", results["cells"], extra=f"; {n_cells} cells of robot.speed, Set I, {CELLS_DURATION:g} s")
        show(f"seeds x{n_cells}", results["cells_seeds"], extra=f"; {n_cells} seeds of one cell")
        if "error" not in results["cells"] and "error" not in results["cells_seeds"]:
            extra_ms = (results["cells"]["wall_s"] - results["cells_seeds"]["wall_s"]) / n_cells * 1e3
            results["cells"]["overhead_ms_per_cell"] = extra_ms
            print(f"  {'cells / seeds':16s} {results['cells']['wall_s'] / results['cells_seeds']['wall_s']:7.2f}x wall; "
                  f"{extra_ms:.2f} ms more per cell", flush=True)

        # The overhead of a 10,000-cell value sweep (composition and validation, no simulation),
        # at four sizes to show how it grows.
        sizes = [20, 50] if args.smoke else [100, 1000] if args.quick else [1000, 2500, 5000, 10000]
        results["overhead"] = {str(k): measure({"kind": "sweep_overhead", "cells": k}) for k in sizes}
        for k, r in results["overhead"].items():
            if "error" in r:
                print(f"  {'overhead x' + k:16s} FAILED: {r['error'].strip().splitlines()[-1]}", flush=True)
                continue
            print(f"  {'overhead x' + k:16s} {r['wall_s']:7.2f} s: master+jobs {r['master_and_jobs_s']:.2f}, compose "
                  f"{r['compose_s']:.2f}, validate {r['validate_s']:.2f} s; {r['ms_per_cell']:.2f} ms a cell, "
                  f"peak {r['rss_mb']:.0f} MB ({r['rss_before_mb']:.0f} MB after the imports)", flush=True)

        results["threshold"] = measure({"kind": "threshold", "sizes": [8, 64] if args.smoke else [8, 16, 32, 64, 128, 256, 1024]})
        results["contacts"] = measure({"kind": "contacts", "sizes": [200] if args.smoke else [1000, 10000],
                                       "repeat": 1 if args.smoke else 3 if args.quick else 7})
        if not args.no_reproduce:
            results["reproduce"] = measure_reproduce()
            if "error" not in results["reproduce"]:
                print(f"  {'reproduce':16s} {results['reproduce']['wall_s']:.2f} s wall", flush=True)

    # The store at scale (bench/store_scale.py): its own CLI sweeps and child measurements.
    if not args.no_store_scale:
        print("  store at scale: 10,000-run CLI sweep and half of it, writes, reads, per-cell analysis ...", flush=True)
        results["store_scale"] = store_scale.measure(_child, timed_command, min(repeat, 3), args.quick, args.smoke)
        print(f"  {'store at scale':16s} {results['store_scale']['wall_s']:.0f} s"
              + (f"; FAILED: {', '.join(results['store_scale']['failed'])}" if results["store_scale"]["failed"] else ""),
              flush=True)

    # Goals
    r = results
    per_core = None
    if core and "error" not in r.get("n15_b1000", {"error": "not run"}) and "error" not in r["reference_n15_b1000"]:
        per_core = r["n15_b1000"]["cpu_rate"] / r["reference_n15_b1000"]["cpu_rate"]
    values = {
        "mixed_vs_reference": _ratio(r.get("mixed"), r.get("reference_mixed")),
        "n15_b20_vs_reference": _ratio(r.get("n15_b20"), r.get("reference_n15_b20")),
        "n15_b1000_vs_reference_per_core": per_core,
        "cli_set2_wall_s": r.get("cli_set2", {}).get("wall_s"),
        "cli_set2_vs_reference": _ratio(r.get("cli_set2"), r.get("reference_cli_set2")),
        "cells_vs_seeds": _ratio(r.get("cells_seeds"), r.get("cells")),
        "overhead_10000_s": _overhead(r.get("overhead", {}))[0],
        "overhead_growth": _overhead(r.get("overhead", {}))[1],
        "n10000_cost_vs_n15": _ratio(r.get("n15_b1000"), r.get("n10000")),
        "sim_set2_wall_s": r.get("n15_b20", {}).get("wall_s"),
        "n10000_rss_mb": r.get("n10000", {}).get("rss_mb"),
        "reproduce_wall_s": r.get("reproduce", {}).get("wall_s"),
        "reproduce_rss_mb": r.get("reproduce", {}).get("rss_mb"),
        **store_scale.values(r.get("store_scale", {})),
    }
    ran = {"core": core, "reproduce": core and not args.no_reproduce, "store": not args.no_store_scale}
    verdicts = {}
    print()
    print(f"{'goal':42s} {'value':>9s} {'target':>10s}  verdict")
    for key, op, target, label in TARGETS:
        v = values[key]
        if not ran["reproduce" if key.startswith("reproduce") else "store" if key.startswith("store_") else "core"]:
            continue
        met = None if v is None else bool(v >= target if op == ">=" else v <= target)
        verdicts[key] = {"value": v, "target": target, "op": op, "met": met, "label": label}
        unit = "x" if "_vs_" in key else ""
        shown = ("-" if args.smoke else "FAILED") if v is None else f"{v:.2f}{unit}"   # --smoke skips some
        print(f"{label:42s} {shown:>9s} {op + ' ' + f'{target:g}' + unit:>10s}  "
              f"{'-' if met is None else 'met' if met else 'NOT MET'}")

    # The profile behind a CLI goal NOT MET (the calling process; its workers are not profiled).
    profiled = {"cli_set2_vs_reference": SET2_SWEEP, "cli_set2_wall_s": SET2_SWEEP, "mixed_vs_reference": None,
                "cells_vs_seeds": None}
    done = set()
    for key, cmd in profiled.items():
        if args.quick or verdicts.get(key, {}).get("met") is not False:
            continue
        cmd = cmd or tuple(r[{"mixed_vs_reference": "mixed", "cells_vs_seeds": "cells"}[key]]["command"]
                           .split()[3:-1])
        if cmd in done:
            continue
        done.add(cmd)
        tmp = Path(tempfile.mkdtemp(prefix="forage-bench-"))
        try:
            prof = measure({"kind": "profile_cli", "args": [*cmd, f"store.root={tmp / 'store'}"]})
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        results.setdefault("profiles", {})[key] = prof
        if "error" in prof:
            print(f"\nprofile of {' '.join(cmd)}: FAILED", flush=True)
            continue
        print(f"\n{verdicts[key]['label']} NOT MET: cProfile of python -m forage {' '.join(cmd)} (this process; "
              f"{prof['wall_s_profiled']:.2f} s profiled, forage imported in {prof['import_s']:.2f} s), by cumulative time:")
        for row in prof["cumulative"][:25]:
            print(f"    {row['cumtime_s']:8.3f} s cum {row['tottime_s']:8.3f} s own {row['calls']:>8d}  {row['function']}")

    if "threshold" in r and "error" not in r["threshold"]:
        paths = [k for k in ("dense", "tree", "grid") if k in r["threshold"]["robots"][0]]
        print(f"\nneighbour search, us per query robot (robots: {' / '.join(paths)}; objects: dense / grid):")
        for kind, cols in (("robots", paths), ("objects", ["dense", "grid"])):
            cells = "  ".join(f"{x['n']}: " + "/".join(f"{x[c] * 1e6:.2f}" for c in cols) for x in r["threshold"][kind])
            print(f"  {kind:8s} {cells}")
    if "contacts" not in r:
        pass
    elif "error" not in r["contacts"]:
        print("\nfull robot-contact query, one trial, ms (best; all methods give the same answer unless marked):")
        for row in r["contacts"]["sizes"]:
            cells = "  ".join(f"{k} {v * 1e3:.2f}{'' if row['same_answer'][k] else ' (DIFFERENT ANSWER)'}"
                              for k, v in row["s"].items())
            faster = "cKDTree" if row["ckdtree_over_grid"] < 1 else "grid"
            print(f"  N={row['n']:<6d} {cells}\n           best cKDTree / best grid = {row['ckdtree_over_grid']:.2f}: "
                  f"{faster} faster")
    else:
        print("\nfull robot-contact query: FAILED")
    load1 = os.getloadavg()
    print(f"\nload average {load0[0]:.2f} before, {load1[0]:.2f} after; {os.cpu_count()} cpus; "
          f"bench took {time.perf_counter() - t_start:.0f} s")

    import numpy
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"results": results, "targets": verdicts,
           "machine": {"cpus": os.cpu_count(), "load_before": load0, "load_after": load1,
                       "python": platform.python_version(), "numpy": numpy.__version__,
                       "platform": platform.platform()},
           "method": "best wall time of --repeat fresh interpreters per measurement; rates include set-up "
                     "(initial placement, draws); ratios are to bench/reference.py timed in the same run on the "
                     "same models (a subset of the seeds, scaled per robot-step); per core: robot-steps per CPU "
                     "second; N>15 arenas scaled by sqrt(N/15), nest too; store at scale: reads are ratios to "
                     "reading the same rows from one Parquet file, writes ms per run in store.write_batch "
                     "(bench/store_scale.py)",
           "quick": args.quick}
    (out / "bench.json").write_text(json.dumps(doc, indent=2))
    print(f"wrote {out / 'bench.json'}")
    failed = [k for k, v in results.items() if isinstance(v, dict) and "error" in v]
    failed += [f"store_scale.{k}" for k in results.get("store_scale", {}).get("failed", [])]
    if failed:
        print(f"FAILED: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
