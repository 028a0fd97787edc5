"""Turning configs into stored runs: batch, simulate, convert records to tables, write.

``execute(cfgs)`` groups the validated configs whose models differ only in the seed, simulates
each group as one batch (``trial.run``), and writes one run per seed to the store. Runs already
complete in the store are skipped (logged), so a rerun of a sweep redoes only what is missing or
incomplete; since a trial's values do not depend on its batch, the rerun writes exactly the
values an uninterrupted sweep would have.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from typing import Optional
from datetime import datetime, timezone

import numpy as np

from . import progress, provenance, store, trial
from .config import ForageConfig, Model, config_hash, model_dict
from .state import PHASES

log = logging.getLogger(__name__)


@dataclass
class Outcome:
    run_id: str
    experiment: str
    seed: int
    status: str   # "done" | "skipped"


def tables(cfg: ForageConfig, model: Model, rec: trial.TrialRecord, run_id: str, wall_s: float, prov: dict) -> dict:
    """The five store tables of one trial as column dicts."""
    dt = cfg.timing.dt
    alg = cfg.algorithm.name
    N = model.n_robots
    r = rec.robots
    robots = dict(r, run_id=[run_id] * N, algorithm=[alg] * N, seed=np.full(N, rec.seed))
    ev = rec.events
    ne = len(ev["robot"])
    events = {
        "run_id": [run_id] * ne, "seed": np.full(ne, rec.seed), "robot": ev["robot"], "seq": np.arange(ne),
        "step": ev["step"], "t": ev["step"] * dt, "kind": np.array(trial.EVENT_KINDS, dtype=object)[ev["kind"].astype(int)],
        "object_type": ev["object_type"], "object": ev["object"], "p1": ev["p1"], "pobj1": ev["pobj1"],
        "pobj2": ev["pobj2"], "x": ev["x"], "y": ev["y"],
    }
    tr = rec.trajectories
    nt = len(tr["robot"])
    trajectories = {
        "run_id": [run_id] * nt, "seed": np.full(nt, rec.seed), "robot": tr["robot"], "step": tr["step"],
        "t": tr["step"] * dt, "x": tr["x"], "y": tr["y"],
        "phase": np.array(PHASES, dtype=object)[tr["phase"].astype(int)], "carrying": tr["carrying"],
        "p1": tr["p1"], "pobj1": tr["pobj1"], "pobj2": tr["pobj2"],
    }
    ob = rec.objects
    no = len(ob["object"])
    objects = {
        "run_id": [run_id] * no, "seed": np.full(no, rec.seed), "object": ob["object"],
        "object_type": ob["object_type"], "step": ob["step"], "t": ob["step"] * dt, "x": ob["x"], "y": ob["y"],
        "kind": np.array(trial.OBJECT_EVENTS, dtype=object)[ob["kind"].astype(int)],
    }
    runs = {
        "run_id": [run_id], "algorithm": [alg], "seed": [rec.seed],
        "config": [json.dumps(model_dict(cfg), sort_keys=True)], "config_hash": [run_id],
        "schema_version": [store.SCHEMA_VERSION], "forage_version": [prov["forage_version"]],
        "created_at": [datetime.now(timezone.utc).isoformat(timespec="seconds")], "wall_s": [wall_s],
        "n_steps": [rec.n_steps], "dt": [dt], "delivered_1": [rec.delivered[0]], "delivered_2": [rec.delivered[1]],
        "n_robots": [N], "rows_robots": [N], "rows_events": [ne], "rows_trajectories": [nt], "rows_objects": [no],
        "git_revision": [prov["git_revision"]], "git_dirty": [prov["git_dirty"]],
        "versions": [json.dumps(prov["versions"], sort_keys=True)], "command": [prov["command"]],
    }
    return {"runs": runs, "robots": robots, "events": events, "trajectories": trajectories, "objects": objects}


def batches(cfgs: list[ForageConfig]) -> list[list[ForageConfig]]:
    """Group configs whose models differ only in seed and experiment name, keeping first-seen order."""
    groups: dict = {}
    for cfg in cfgs:
        groups.setdefault(Model.from_config(cfg).batch_key(), []).append(cfg)
    return list(groups.values())


def execute(cfgs: list[ForageConfig], max_batch: int = 256, bar: Optional[progress.Sweep] = None) -> list[Outcome]:
    """Simulate and store every config; skip the runs already complete in the store.

    Every config is validated and every store root checked writable before the first trial
    runs; orphaned temporary files of dead writers are removed. A run that is present but
    incomplete (killed writer, truncated file, wrong row count) is simulated and written again.

    Raises:
        ConfigError: a config breaks a rule (nothing simulated or written).
        StoreError: a store root is not writable, or a write failed (that run is left absent).

    ``bar`` (forage.progress) is advanced per run; by default nothing is shown.
    """
    for c in cfgs:  # pre-flight: all configs valid before any work
        Model.from_config(c)
    for root in sorted({c.store.root for c in cfgs}):
        store.check_writable(root)
        for orphan in store.clean_orphans(root):
            log.info("removed orphaned temporary file %s (its writer is gone)", orphan)
    prov = provenance.collect()
    bar = bar if bar is not None else progress.Sweep.off()
    out: list[Outcome] = []
    for group in batches(cfgs):
        todo = []
        for cfg in group:
            rid = config_hash(cfg)
            problems = store.run_problems(cfg.store.root, cfg.experiment, rid, rid)
            if not problems:
                log.info("run %s (experiment=%s seed=%d) already complete in %s: skipped", rid, cfg.experiment, cfg.seed, cfg.store.root)
                out.append(Outcome(rid, cfg.experiment, cfg.seed, "skipped"))
                bar.advance(1)
                continue
            if store.run_status(cfg.store.root, cfg.experiment, rid) != "missing":
                log.info("run %s (experiment=%s seed=%d) incomplete in %s (%s): redone", rid, cfg.experiment, cfg.seed,
                         cfg.store.root, "; ".join(problems))
            todo.append(cfg)
        for i in range(0, len(todo), max_batch):
            chunk = todo[i:i + max_batch]
            model = Model.from_config(chunk[0])
            t0 = time.perf_counter()
            with bar.trial(model.n_steps, len(chunk)) as tick:
                recs = trial.run(model, [c.seed for c in chunk], progress=tick)
            wall = (time.perf_counter() - t0) / len(chunk)
            for cfg, rec in zip(chunk, recs):
                rid = config_hash(cfg)
                store.write_run(cfg.store.root, cfg.experiment, rid, tables(cfg, Model.from_config(cfg), rec, rid, wall, prov),
                                dict(prov, config=model_dict(cfg), config_hash=rid))
                log.info("run %s (experiment=%s seed=%d) written to %s", rid, cfg.experiment, cfg.seed, cfg.store.root)
                out.append(Outcome(rid, cfg.experiment, cfg.seed, "done"))
            bar.advance(len(chunk))
    return out
