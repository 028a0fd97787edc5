"""Golden records: save every record of a fixed set of cases, compare a later version with them.

    python bench/golden.py save DIR      # before a change
    python bench/golden.py compare DIR   # after it: exits 1 naming the first array that differs

A refactor of the core must leave every record bit-identical (or name the deliberate change).
The cases cover the three algorithms, both pick-up update modes, both arenas, per-type parameters,
the dense and grid neighbour paths, a crowded batch and a single trial, the rate supply and the
schedules. Cases added later (and
the nest's records, added with the nest) are compared only against a set saved after them.
"""
from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from forage import composition
from forage import trial
from forage.config import from_dict
from forage.model import Model

composition.register()   # the schema and the launcher plugin

CASES = {
    "set1": (["+experiment=set1"], range(6)),
    "set2": (["+experiment=set2"], range(6)),
    "set2_trip": (["+experiment=set2", "algorithm.pickup.update=trip"], range(4)),
    "set2_types": (["+experiment=set2", "algorithm.pickup.delta=[0.001,0.004]", "algorithm.pickup.p_initial=[0.05,0.1]"], range(3)),
    "set1_fast": (["+experiment=set1", "robot.speed=0.3"], range(4)),
    "set2_fast": (["+experiment=set2", "robot.speed=0.3"], range(4)),
    "circle": (["+experiment=set2", "arena=circle", "timing.duration=60"], range(3)),
    "single": (["+experiment=set2"], [7]),
    "crowded": (["+experiment=set1", "swarm.robots=60", "arena.side=2.0", "timing.duration=60"], range(3)),
    "grid": (["+experiment=set1", "swarm.robots=300", "swarm.objects=[200,200]", "arena.side=8.0",
              "timing.duration=20", "timing.search_time=10"], range(2)),
    "wide_batch": (["+experiment=set1", "timing.duration=30", "timing.search_time=10"], range(300)),
    "threshold": (["+experiment=set1", "algorithm=threshold"], range(4)),
    "threshold_learn": (["+experiment=set1", "algorithm=threshold", "algorithm.threshold.response=sigmoid",
                         "algorithm.threshold.learn=true", "timing.duration=60"], range(4)),
    # supply=rate (docs/model.md sec. 1): an empty start, appearances capped by the floor
    "rate": (["+experiment=set1", "supply=rate", "supply.rate=0.2", "supply.initial=0", "timing.duration=90"], range(3)),
    "rate_set2": (["+experiment=set2", "supply=rate", "supply.rate=[0.05,0.6]", "supply.initial=[2,0]",
                   "timing.duration=90"], range(3)),
    # The schedules (docs/model.md sec. 7), saved with the branch that added them.
    "supply_schedule": (["+experiment=set2", "supply=rate", "supply.initial=0",
                         "supply.schedule=[[0,0.25],[30,0.01],[60,[0.1,0.4]]]", "timing.duration=90"], range(3)),
    "swarm_schedule": (["+experiment=set1", "swarm.robots=30", "swarm.schedule=[[0,15],[30,30],[60,5]]",
                        "timing.duration=90"], range(3)),
    "swarm_threshold": (["+experiment=set1", "algorithm=threshold", "algorithm.threshold.learn=true", "swarm.robots=25",
                         "swarm.schedule=[[0,20],[30,6],[45,11]]", "timing.duration=60"], range(3)),
    "leave_schedule": (["+experiment=set2", "algorithm.leave.rule=fixed",
                        "algorithm.leave.schedule=[[0,0.01],[100,0.06],[200,0.02]]"], range(3)),
}


def composed(overrides):
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        cfg = compose("config", overrides=list(overrides))
    return from_dict(copy.deepcopy(OmegaConf.to_container(cfg, resolve=True)))


def records(name):
    overrides, seeds = CASES[name]
    recs = trial.run(Model.from_config(composed(overrides)), list(seeds))
    out = {}
    for r in recs:
        for table in ("robots", "events", "trajectories", "objects", "nest"):
            for col, v in (getattr(r, table) or {}).items():
                out[f"{r.seed}/{table}/{col}"] = np.asarray(v)
        out[f"{r.seed}/delivered"] = np.asarray(r.delivered)
    return out


def main(argv):
    mode, folder = argv[1], Path(argv[2])
    names = argv[3:] or list(CASES)
    folder.mkdir(parents=True, exist_ok=True)
    bad = 0
    for name in names:
        got = records(name)
        path = folder / f"{name}.npz"
        if mode == "save":
            np.savez(path, **got)
            print(f"saved {name}: {len(got)} arrays")
            continue
        if not path.exists():
            print(f"{name}: not in the saved set (a case added after it)")
            continue
        want = dict(np.load(path))
        newer = {k for k in set(got) - set(want) if "/nest/" in k}
        if newer:   # a set saved before the nest existed: the other records must be unchanged
            got = {k: v for k, v in got.items() if k not in newer}
        if set(want) != set(got):
            print(f"{name}: keys differ: {sorted(set(want) ^ set(got))[:5]}")
            bad += 1
            continue
        diff = [k for k in want if want[k].shape != got[k].shape or not np.array_equal(want[k], got[k], equal_nan=want[k].dtype.kind == "f")]
        print(f"{name}: {'identical' if not diff else 'DIFFERS in ' + ', '.join(diff[:5])}")
        bad += bool(diff)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
