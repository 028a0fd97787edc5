"""What a tuning costs beyond its runs: ``hydra/sweeper=tune`` against the same runs as a plain sweep.

    .venv/bin/python bench/tune_cost.py [--repeats 2] [--trials 48] [--seeds 5] [--held-out 10] [--top 4]

Each repeat, in a fresh scratch folder and store: (1) the tuning of README's example (Set I,
``algorithm.leave.delta`` and ``algorithm.leave.p_min`` on log intervals, net_energy), run as
``python -m forage ... -m hydra/sweeper=tune`` with forage's launcher on every core; (2) the runs
it made (every tuning and held-out run, read from its trials.parquet), composed once and run as
one plain sweep through ``forage.runs.execute`` on every core (what forage's launcher runs for a
sweep) into a fresh store, in a fresh interpreter. The run ids of (2) are checked equal to those
of (1). Printed: wall and CPU seconds (every process of each) and their ratios, the tuner's overhead.
"""
from __future__ import annotations

import argparse
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PLAIN = r'''
import copy, sys
import pandas as pd
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf
import forage.__main__  # noqa: F401  (the schema)
from forage import launcher, runs
from forage.config import config_hash, from_dict

trials = pd.read_parquet(sys.argv[1])
with initialize_config_module(version_base="1.3", config_module="forage.conf"):
    base = OmegaConf.to_container(compose("config", overrides=["+experiment=set1", f"store.root={sys.argv[2]}"]), resolve=True)
base.pop("hydra", None)
keys = [k for k in trials.columns if k.startswith("algorithm.")]
cfgs = []
for row in trials.to_dict("records"):
    d = copy.deepcopy(base)
    for k in keys:
        d["algorithm"]["leave"][k.rsplit(".", 1)[1]] = row[k]
    d["seed"] = int(row["seed"])
    cfgs.append(from_dict(d))
assert [config_hash(c) for c in cfgs] == list(trials["run_id"]), "not the tuning's runs"
out = runs.execute(cfgs, n_jobs=int(sys.argv[3]) or launcher.cores())
assert {o.status for o in out} == {"done"}, {o.status for o in out}
print(len(cfgs))
'''


def tune(folder: Path, a) -> float:
    cmd = [sys.executable, "-m", "forage", "+experiment=set1", "-m", "hydra/sweeper=tune",
           "algorithm.leave.delta=tag(log,interval(1e-5,1e-2))", "algorithm.leave.p_min=tag(log,interval(1e-6,1e-2))",
           "hydra.sweeper.objective=net_energy", f"hydra.sweeper.trials={a.trials}", f"hydra.sweeper.seeds={a.seeds}",
           f"hydra.sweeper.held_out={a.held_out}", f"hydra.sweeper.top={a.top}", "hydra.sweeper.name=bench",
           *([f"hydra.sweeper.batch={a.batch}"] if a.batch else []), *([f"hydra.launcher.n_jobs={a.n_jobs}"] if a.n_jobs else [])]
    return timed(lambda: subprocess.run(cmd, cwd=folder, check=True, capture_output=True))[:2]


def timed(fn) -> tuple:
    """(wall s, CPU s of the child processes, fn's result)."""
    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    out = fn()
    r1, t1 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    return t1 - t0, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime), out


def plain(folder: Path, n_jobs) -> tuple[float, float, int]:
    trials = folder / "outputs" / "tune" / "bench" / "trials.parquet"
    args = [sys.executable, "-c", PLAIN, str(trials), str(folder / "plain_store"), str(n_jobs or 0)]
    wall, cpu, res = timed(lambda: subprocess.run(args,
                                                  cwd=folder, check=True, capture_output=True, text=True))
    return wall, cpu, int(res.stdout.split()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--trials", type=int, default=48)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--held-out", type=int, default=10)
    ap.add_argument("--top", type=int, default=4)
    ap.add_argument("--batch", type=int, default=None, help="hydra.sweeper.batch (default: the tuner's)")
    ap.add_argument("--n-jobs", type=int, default=None, help="worker processes of both (default: every core; "
                    "1: all in one process, where the CPU seconds count every run: workers' are not counted)")
    a = ap.parse_args()
    for r in range(a.repeats):
        folder = Path(tempfile.mkdtemp(prefix="tune_cost_"))
        try:
            t, tc = tune(folder, a)
            p, pc, n = plain(folder, a.n_jobs)
            print(f"repeat {r}: tuning {t:.1f} s wall, {tc:.1f} s CPU; the same {n} runs as a plain sweep {p:.1f} s wall, "
                  f"{pc:.1f} s CPU; ratios {t / p:.2f} wall, {tc / pc:.2f} CPU", flush=True)
        finally:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
