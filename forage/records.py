"""Records to tables: one trial's records (``trial.TrialRecord``) as the columns of the store's
tables; the columns and their order come from store.SCHEMAS."""
from __future__ import annotations

import functools
import json
from datetime import datetime, timezone
from typing import Sequence

import numpy as np
import pyarrow as pa

from . import store, trial
from .config import ForageConfig, model_dict
from .model import Model
from .state import PHASES


@functools.lru_cache(maxsize=None)
def _fields(table: str) -> tuple:
    """(name, numpy dtype or None for a string column) of each column of ``store.SCHEMAS[table]``."""
    return tuple((f.name, None if pa.types.is_string(f.type) else np.dtype(f.type.to_pandas_dtype()))
                 for f in store.SCHEMAS[table])


def _named(names: Sequence[str], codes: np.ndarray) -> pa.Array:
    """Codes 0..k-1 as the strings ``names[code]``."""
    return pa.array(list(names), pa.string()).take(pa.array(codes.astype(np.int64)))


def _columns(table: str, cols: dict, per_run: dict) -> dict:
    """The columns of ``store.SCHEMAS[table]``: from ``cols`` (one value per row), else the
    run's value from ``per_run`` repeated on every row."""
    n = len(next(iter(cols.values())))
    out = {}
    optional = store.OPTIONAL.get(table, ())
    for name, dtype in _fields(table):
        if name in cols:
            out[name] = cols[name]
        elif name in optional:
            continue   # algorithm=threshold only: a file without it reads it as nulls
        elif name not in per_run:
            raise KeyError(f"no value for column {table}.{name} of store.SCHEMAS in the trial's records")
        elif dtype is None:
            out[name] = pa.repeat(per_run[name], n)   # ~25x faster than a list of n equal strings
        else:
            out[name] = np.full(n, per_run[name], dtype=dtype)
    return out


def _phases(tr: dict) -> pa.Array:
    """The phase names of the trajectory samples; a robot not part of the swarm (swarm.schedule:
    state.INACTIVE, -1) is ``inactive`` (docs/model.md sec. 7)."""
    if not (tr["phase"] < 0).any():
        return _named(PHASES, tr["phase"])
    return _named(PHASES + ("inactive",), tr["phase"] % (len(PHASES) + 1))


def tables(cfg: ForageConfig, model: Model, rec: trial.TrialRecord, run_id: str, wall_s: float, prov: dict) -> dict:
    """The six store tables of one trial as column dicts (names and order of store.SCHEMAS)."""
    dt = cfg.timing.dt
    ev, tr, ob, ne = rec.events, rec.trajectories, rec.objects, rec.nest
    per_run = {"run_id": run_id, "algorithm": cfg.algorithm.name, "seed": rec.seed}
    out = {
        "robots": _columns("robots", rec.robots, per_run),
        "events": _columns("events", dict(ev, seq=np.arange(len(ev["robot"])), t=ev["step"] * dt,
                                          kind=_named(trial.EVENT_KINDS + trial.CHANGE_KINDS, ev["kind"])), per_run),
        "trajectories": _columns("trajectories", dict(tr, t=tr["step"] * dt, phase=_phases(tr)), per_run),
        "objects": _columns("objects", dict(ob, t=ob["step"] * dt, kind=_named(trial.OBJECT_EVENTS, ob["kind"])), per_run),
        "nest": _columns("nest", dict(ne, t=ne["step"] * dt), per_run),
    }
    row = dict(
        per_run, config=json.dumps(model_dict(cfg), sort_keys=True), config_hash=run_id,
        schema_version=store.SCHEMA_VERSION, created_at=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        wall_s=wall_s, n_steps=rec.n_steps, dt=dt, delivered_1=rec.delivered[0], delivered_2=rec.delivered[1],
        n_robots=model.n_robots, versions=json.dumps(prov["versions"], sort_keys=True),
        **{k: prov[k] for k in ("forage_version", "git_revision", "git_dirty", "command")},
        **{f"rows_{t}": len(next(iter(out[t].values()))) for t in out},
    )
    out["runs"] = _columns("runs", {k: [v] for k, v in row.items()}, {})
    return out
