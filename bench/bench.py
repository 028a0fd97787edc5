"""Throughput benchmark of forage (``make bench``): a script, not a test.

Prints a table and writes ``outputs/bench/bench.json``:

* robot-steps per second of ``forage.trial.run`` for N=15 robots at B=1, 20 and 1000 trials,
  and for N=1000 and N=10000 robots in one arena, the arena side scaled by sqrt(N/15) (and the
  nest radius with it) with objects at the paper's density (65 on 3 m x 3 m);
* the per-robot Python reference (bench/reference.py, the same model one robot at a time) on
  the same machine, and the ratio forage / reference;
* the wall time of the Set II sweep of 20 seeds through the CLI (a fresh interpreter, imports
  included, into a temporary store) and of the simulation alone (``trial.run`` of the 20 seeds);
* the reproduction (both sweeps and the figure pipelines, as ``make reproduce``) unless
  ``--no-reproduce``;
* the neighbour-search threshold: dense against grid query time by trial size;
* peak resident memory (RSS) of every measurement.

Every measurement runs in its own interpreter (so its peak RSS is its own) and is repeated
``--repeat`` times; the best wall time is kept, since other work on a shared machine only ever
makes a run slower. CPU time is reported next to it, and the load average before and after.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SWEEP = ("+experiment=set2", "-m", "seed=range(20)")

# Targets of issue 5 (robot-steps/s, seconds, MB).
TARGETS = {
    "n15_b20_rate": 2.0e6, "n15_b20_vs_reference": 5.0, "n15_b1000_rate": 3.0e6,
    "n10000_rate": 1.0e6, "n10000_cost_vs_n15": 3.0, "cli_wall_s": 3.0, "sim_wall_s": 0.5,
    "reproduce_wall_s": 30.0, "reproduce_rss_mb": 500.0, "n10000_rss_mb": 2000.0,
}


# ---------------------------------------------------------------------------------------------
# Child side: one measurement in this interpreter, printed as JSON.


def _config(robots: int, duration: float, experiment: str = "set2"):
    """The paper's Set II (or Set I) config; more robots: a larger arena at the same densities."""
    from forage.config import AlgorithmConfig, ForageConfig, PickupRule, VDRRule

    cfg = ForageConfig()
    cfg.experiment = experiment
    if experiment == "set2":   # Tables V-IX
        cfg.timing.search_time = 25.0
        cfg.algorithm = AlgorithmConfig(name="modified", leave=VDRRule(delta=0.0015),
                                        pickup=PickupRule(p_initial=0.075, p_min=0.002, p_max=0.15, delta=0.0025))
    else:                      # Tables I-IV
        cfg.timing.search_time = 15.0
    cfg.timing.duration = duration
    cfg.timing.search_time = min(cfg.timing.search_time, duration)
    scale = math.sqrt(robots / 15)
    cfg.swarm.robots = robots
    cfg.arena.side = 3.0 * scale
    cfg.arena.nest_radius = 0.3 * scale
    m = round(65 * robots / 15)
    cfg.swarm.objects = [m * 30 // 65, m - m * 30 // 65]
    return cfg


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child_trial(spec: dict) -> dict:
    from forage import trial
    from forage.config import Model

    model = Model.from_config(_config(spec["robots"], spec["duration"]))
    seeds = list(range(spec["batch"]))
    if spec.get("reference"):
        sys.path.insert(0, str(REPO / "bench"))
        import reference
        run = lambda: reference.run(model, seeds)
    else:
        run = lambda: trial.run(model, seeds)
    t0, c0 = time.perf_counter(), time.process_time()
    recs = run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = model.n_steps * model.n_robots * len(seeds)
    return {"robot_steps": steps, "wall_s": wall, "cpu_s": cpu, "rate": steps / wall,
            "delivered": int(sum(sum(r.delivered) for r in recs)), "rss_mb": _rss_mb()}


def child_threshold(spec: dict) -> dict:
    """Seconds per query robot of the dense and grid paths, robots and objects, by trial size."""
    import numpy as np

    from forage import neighbours

    rng = np.random.default_rng(0)
    out = {"robots": [], "objects": []}
    for n in spec["sizes"]:
        side = 3.0 * math.sqrt(n / 15)
        B = max(1, 4096 // n)
        x, y = rng.uniform(-side / 2, side / 2, (2, B, n))
        active = rng.random((B, n)) < 0.9
        row = {"n": n}
        for method in ("dense", "grid"):
            best = math.inf
            for _ in range(5):
                t0 = time.perf_counter()
                neighbours.robot_contacts(x, y, active, 0.08, method=method)
                best = min(best, time.perf_counter() - t0)
            row[method] = best / (B * n)
        out["robots"].append(row)
        m = round(65 * n / 15)
        opos = rng.uniform(-side / 2, side / 2, (B, m, 2))
        on = np.ones((B, m), bool)
        q = rng.integers(0, B * n, B * n // 6)     # about the share the clearance queries
        row = {"n": m}
        for grid in (False, True):
            oc = neighbours.ObjectContacts(opos, on, 0.07, side / 2, cell=0.23, grid=grid)
            best = math.inf
            for _ in range(5):
                t0 = time.perf_counter()
                oc.query(x.ravel()[q], y.ravel()[q], q // n, np.full(q.size, -1))
                best = min(best, time.perf_counter() - t0)
            row["grid" if grid else "dense"] = best / max(1, q.size)
        out["objects"].append(row)
    return out


def child_main(spec: dict) -> None:
    result = child_threshold(spec) if spec["kind"] == "threshold" else child_trial(spec)
    print(json.dumps(result))


# ---------------------------------------------------------------------------------------------
# Parent side


def measure(spec: dict, repeat: int) -> dict:
    """Run a child ``repeat`` times; the best wall time, its CPU time, the largest RSS."""
    runs = []
    for _ in range(repeat):
        res = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True,
                             text=True, check=True, cwd=REPO)
        runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    if spec["kind"] == "threshold":
        return runs[-1]
    best = min(runs, key=lambda r: r["wall_s"])
    return dict(best, rss_mb=max(r["rss_mb"] for r in runs), repeats=[r["wall_s"] for r in runs])


def timed_command(cmd: list, cwd: Path) -> tuple[float, float]:
    """(wall seconds, peak RSS MB) of a command, RSS measured with a wrapper interpreter."""
    wrapper = ("import resource, runpy, sys, time; t=time.perf_counter(); sys.argv=sys.argv[1:]; "
               "code=0\ntry:\n    runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)\n"
               "except SystemExit as e:\n    code=e.code or 0\n"
               "print('BENCH', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); sys.exit(code)")
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", wrapper, *cmd], cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-3000:]}")
    rss = [int(l.split()[1]) for l in res.stderr.splitlines() if l.startswith("BENCH ")]
    return wall, rss[-1] / 1024


def measure_cli(repeat: int, extra: tuple) -> dict:
    walls, rss = [], 0.0
    for _ in range(repeat):
        tmp = Path(tempfile.mkdtemp(prefix="forage-bench-"))
        try:
            w, r = timed_command(["forage", *SWEEP, f"store.root={tmp / 'store'}", *extra], tmp)
            walls.append(w)
            rss = max(rss, r)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return {"wall_s": min(walls), "repeats": walls, "rss_mb": rss,
            "command": "python -m forage " + " ".join(SWEEP + ("store.root=<tmp>",) + extra)}


def measure_reproduce(extra: tuple) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="forage-bench-"))
    try:
        steps, rss, t0 = {}, 0.0, time.perf_counter()
        for exp in ("set1", "set2"):
            w, r = timed_command(["forage", f"+experiment={exp}", "-m", "seed=range(20)",
                                  f"store.root={tmp / 'store'}", *extra], tmp)
            steps[exp], rss = w, max(rss, r)
        w, r = timed_command(["pipelines", "--store", str(tmp / "store"), "--out", str(tmp / "out")], tmp)
        steps["pipelines"], rss = w, max(rss, r)
        return {"wall_s": time.perf_counter() - t0, "steps_s": steps, "rss_mb": rss}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def sweeper_option() -> tuple:
    """Select forage's sweeper on the command line unless the config already does."""
    text = (REPO / "conf" / "config.yaml").read_text()
    return () if "hydra/sweeper: forage" in text else ("hydra/sweeper=forage",)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "outputs" / "bench"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="short runs, one repeat (a smoke run)")
    ap.add_argument("--no-reproduce", action="store_true")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child_main(json.loads(args.child))
    repeat = 1 if args.quick else args.repeat
    q = 0.1 if args.quick else 1.0
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    cases = {
        "n15_b1": dict(robots=15, batch=1, duration=300.0 * q),
        "n15_b20": dict(robots=15, batch=20, duration=300.0),          # the mission's batch
        "n15_b1000": dict(robots=15, batch=1000, duration=60.0 * q),
        "n1000": dict(robots=1000, batch=1, duration=100.0 * q),
        "n10000": dict(robots=10000, batch=1, duration=40.0 * q),
        "reference_n15": dict(robots=15, batch=1, duration=300.0 * q, reference=True),
    }
    results = {}
    for name, spec in cases.items():
        results[name] = measure(dict(spec, kind="trial"), 1 if name == "reference_n15" and args.quick else repeat)
        r = results[name]
        print(f"  {name:14s} {r['rate'] / 1e6:7.3f} M robot-steps/s  (best of {len(r['repeats'])}: "
              f"{r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} s cpu, {r['rss_mb']:.0f} MB)", flush=True)
    # The simulation alone of the mission's sweep is the n15_b20 run: Set II, seeds 0..19.
    extra = sweeper_option()
    results["cli_set2_20"] = measure_cli(repeat, extra)
    print(f"  {'cli_set2_20':14s} {results['cli_set2_20']['wall_s']:.2f} s wall", flush=True)
    results["threshold"] = measure(dict(kind="threshold", sizes=[8, 16, 32, 64, 128, 256, 1024]), 1)
    if not args.no_reproduce:
        results["reproduce"] = measure_reproduce(extra)
        print(f"  {'reproduce':14s} {results['reproduce']['wall_s']:.2f} s wall", flush=True)

    ref = results["reference_n15"]["rate"]
    per15 = 1 / results["n15_b1000"]["rate"]
    checks = {
        "n15_b20_rate": (results["n15_b20"]["rate"], ">="),
        "n15_b20_vs_reference": (results["n15_b20"]["rate"] / ref, ">="),
        "n15_b1000_rate": (results["n15_b1000"]["rate"], ">="),
        "n10000_rate": (results["n10000"]["rate"], ">="),
        "n10000_cost_vs_n15": ((1 / results["n10000"]["rate"]) / per15, "<="),
        "cli_wall_s": (results["cli_set2_20"]["wall_s"], "<="),
        "sim_wall_s": (results["n15_b20"]["wall_s"], "<="),
        "n10000_rss_mb": (results["n10000"]["rss_mb"], "<="),
    }
    if "reproduce" in results:
        checks["reproduce_wall_s"] = (results["reproduce"]["wall_s"], "<=")
        checks["reproduce_rss_mb"] = (results["reproduce"]["rss_mb"], "<=")
    verdicts = {k: {"value": v, "target": TARGETS[k], "op": op,
                    "met": bool(v >= TARGETS[k] if op == ">=" else v <= TARGETS[k])} for k, (v, op) in checks.items()}

    print()
    print(f"{'measurement':34s} {'value':>12s} {'target':>12s}  verdict")
    labels = {
        "n15_b20_rate": "N=15, B=20 robot-steps/s", "n15_b20_vs_reference": "N=15, B=20 / per-robot reference",
        "n15_b1000_rate": "N=15, B=1000 robot-steps/s", "n10000_rate": "N=10000 robot-steps/s",
        "n10000_cost_vs_n15": "N=10000 cost / N=15 B=1000 cost", "cli_wall_s": "Set II sweep, CLI wall s",
        "sim_wall_s": "Set II sweep, simulation alone s", "reproduce_wall_s": "reproduction wall s",
        "reproduce_rss_mb": "reproduction peak RSS MB", "n10000_rss_mb": "N=10000 peak RSS MB",
    }
    for k, v in verdicts.items():
        fmt = (lambda x: f"{x / 1e6:.2f} M") if k.endswith("_rate") else (lambda x: f"{x:.2f}")
        print(f"{labels[k]:34s} {fmt(v['value']):>12s} {v['op'] + ' ' + fmt(v['target']):>12s}  "
              f"{'met' if v['met'] else 'NOT MET'}")
    print(f"\nN=15 B=1 {results['n15_b1']['rate'] / 1e6:.3f} M/s, N=1000 {results['n1000']['rate'] / 1e6:.3f} M/s, "
          f"reference {ref / 1e6:.3f} M/s (forage B=1 / reference {results['n15_b1']['rate'] / ref:.1f}x)")
    print("neighbour search, us per query robot (dense / grid):")
    for kind in ("robots", "objects"):
        cells = "  ".join(f"{r['n']}: {r['dense'] * 1e6:.2f}/{r['grid'] * 1e6:.2f}" for r in results["threshold"][kind])
        print(f"  {kind:8s} {cells}")
    load1 = os.getloadavg()
    print(f"load average {load0[0]:.2f} before, {load1[0]:.2f} after; {os.cpu_count()} cpus; "
          f"bench took {time.perf_counter() - t_start:.0f} s")

    import numpy
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"results": results, "targets": verdicts,
           "machine": {"cpus": os.cpu_count(), "load_before": load0, "load_after": load1,
                       "python": platform.python_version(), "numpy": numpy.__version__,
                       "platform": platform.platform()},
           "method": "best wall time of --repeat fresh interpreters per measurement; rates include "
                     "setup (initial placement, draws); N>15 arenas scaled by sqrt(N/15), nest too",
           "quick": args.quick}
    (out / "bench.json").write_text(json.dumps(doc, indent=2))
    print(f"wrote {out / 'bench.json'}")


if __name__ == "__main__":
    main()
