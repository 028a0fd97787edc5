"""A tuning's outputs in ``<out>/tune/<name>/``: ``trials.parquet`` and ``best.yaml`` (Optuna's
journal, ``journal.log``, is written by Optuna; the figure by ``python -m pipelines.tuning``).

``trials.parquet``: one row per trial (or extra candidate), cell and seed: ``trial`` (Optuna's
number; the extra candidates -1, -2, ...), ``state`` (complete, failed, extra), one column per
parameter (named by its key), ``cell`` (the cell's overrides, "" without cells), ``seed``,
``role`` (``tuning`` or ``held_out``), ``value`` (the run's value), ``score`` (the trial's value
on that role's seeds), ``run_id`` (null where the config was rejected), ``reason`` (why a
trial failed, else null), ``direction`` (the objective's) and ``chosen`` (the rows of the chosen
candidate), ordered by role, trial, cell and seed.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import pandas as pd
import yaml

from .space import value_text

TRIALS = "trials.parquet"
BEST = "best.yaml"
JOURNAL = "journal.log"


def trials_frame(results: Sequence[dict], keys: Sequence[str], direction: str, chosen=None) -> pd.DataFrame:
    """The rows of ``trials.parquet`` from evaluated candidates.

    Args:
        results: one dict per candidate and role: number, state, params, role, value (the
            trial's), reason, rows (cell, seed, run_id, value per run).
        keys: the parameter columns, in order.
        direction: the objective's (maximize, minimize), on every row.
        chosen: the number of the chosen candidate (its rows have ``chosen`` true), or None.
    """
    frames = []
    for r in results:
        rows = pd.DataFrame(r["rows"], columns=["cell", "seed", "run_id", "value"])
        rows = rows.assign(trial=r["number"], state=r["state"], role=r["role"], score=r["value"], reason=r["reason"])
        for k in keys:
            rows[k] = r["params"].get(k)
        frames.append(rows)
    cols = ["trial", "state", *keys, "cell", "seed", "role", "value", "score", "run_id", "reason", "direction", "chosen"]
    if not frames:
        return pd.DataFrame(columns=cols)
    out = pd.concat(frames, ignore_index=True).assign(direction=direction)
    out["chosen"] = out["trial"] == chosen if chosen is not None else False
    out = out[cols]
    out["role_order"] = out["role"].map({"tuning": 0, "held_out": 1})
    out = out.sort_values(["role_order", "trial", "cell", "seed"], kind="stable").drop(columns="role_order")
    out = out.astype({"trial": "int64", "seed": "int64", "value": "float64", "score": "float64",
                      "run_id": "string", "reason": "string", "state": "string", "cell": "string", "role": "string"})
    return out.reset_index(drop=True)


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def write_trials(folder: Path, frame: pd.DataFrame) -> Path:
    path = Path(folder) / TRIALS
    _atomic(path, lambda tmp: frame.to_parquet(tmp, index=False))
    return path


def nested(flat: dict) -> dict:
    """{"a.b": 1} -> {"a": {"b": 1}}."""
    out: dict = {}
    for key, v in flat.items():
        node = out
        *head, last = key.split(".")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = v
    return out


def write_best(folder: Path, name: str, fixed: Sequence[str], groups: dict, params: dict, header: Sequence[str]) -> Path:
    """``best.yaml``: the chosen setting as an experiment overlay (``# @package _global_``, the
    fixed overrides' experiment and groups in its defaults list, their values and the chosen
    parameters below), with the command line that runs it in its header.

    Args:
        fixed: the tuning's fixed overrides (``+experiment=set1``, ``swarm.robots=20``, ...).
        groups: the config groups (a fixed ``group=option`` goes to the defaults list).
        params: the chosen parameters, key -> value.
        header: comment lines (the scores).
    """
    defaults, values = [], {}
    fixed = [o for o in fixed if not o.lstrip("+~").startswith("store.")]   # where runs go is no setting
    for o in fixed:
        key, _, value = o.partition("=")
        bare = key.lstrip("+~")
        if bare == "experiment":
            defaults.append(value)
        elif bare in groups:
            defaults.append({f"override /{bare}": value})
        else:
            values[bare] = yaml.safe_load(value)
    values.update(params)
    body = ({"defaults": defaults + ["_self_"]} if defaults else {}) | nested(values)
    command = " ".join(["python -m forage", *fixed, *(f"{k}={value_text(v)}" for k, v in params.items())])
    lines = ["# @package _global_", f"# The setting chosen by the tuning {name} (hydra/sweeper=tune).",
             *(f"# {h}" for h in header), "# On the command line:", f"#   {command}",
             "# As an experiment overlay: copy this file to conf/experiment/<label>.yaml and run +experiment=<label>.",
             yaml.safe_dump(body, sort_keys=False, default_flow_style=False).rstrip()]
    path = Path(folder) / BEST
    _atomic(path, lambda tmp: tmp.write_text("\n".join(lines) + "\n"))
    return path
