"""Efficiency of foraging per run, measured in one place: robot-seconds outside the nest, items, energy.

Every study that weighs items against the robots' time (the baselines, the adaptation study)
reads these quantities from here, so they mean one thing everywhere. ``from_events`` works on
an events frame; ``read`` reads an experiment of the store, a bounded number of runs at a time.

The definitions (trips, read-outs, the columns, ``ENERGY_PER_ITEM``, the nest's dry risk) and
the functions that compute them from a run's tables, ``from_events`` and ``dry_risk``, live in
``forage.measures``, below both the studies and the tuner (``hydra/sweeper=tune``), and are
imported here: one definition, whoever measures.

**Windows** (``windows``, ``edges``). The same quantities per time window [a, b) of a run: the
differences of the read-outs at the window's edges, e.g. every 60 s, or the phases of a schedule
(``edges(..., config=...)``): the one way every study reads how the swarm responds to a change.

**Energy** (``with_energy``): the nest's energy under an accounting (``forage.measures.Costs``,
``ACCOUNTINGS``) from the same read-outs, with the active robot-seconds of each run's group and
schedule; ``windows`` carries both through as differences, so a window's energy is what the
nest gained in it.
"""
from __future__ import annotations

import json
import logging
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from forage import store
from forage.measures import (ACCOUNTINGS, COLUMNS, DRY_COLUMNS, ENERGY_PER_ITEM, EVENT_COLUMNS,  # noqa: F401
                             NEST_COLUMNS, FAIL, STAGE, Costs, active_robot_seconds, dry_risk, from_events)
from forage.measures import energy as nest_energy

from ..base.load import MissingData, experiments_in

log = logging.getLogger(__name__)

RUN_COLUMNS = ["experiment", "seed", "n_robots", "config"]   # added by ``read``, after COLUMNS
RUNS_COLUMNS = ["run_id", "seed", "config", "n_steps", "dt", "n_robots", "delivered_1", "delivered_2"]
WINDOW_COLUMNS = ["run_id", "start", "end", "delivered", "robot_seconds_out", "robot_seconds_searching",
                  "robot_seconds_returning", "efficiency", "net_energy", "energy_per_item"]


def read(root, experiment: str, run_ids: Optional[Sequence[str]] = None,
         until: Optional[Sequence[float]] = None, energy_per_item: float = ENERGY_PER_ITEM,
         chunk: int = 500) -> pd.DataFrame:
    """``from_events`` of an experiment's complete runs, with each run's experiment, seed, n_robots, config.

    Reads the runs table and the events of kinds ``STAGE`` (strict reads), ``chunk`` runs at a
    time, so memory stays bounded by the chunk whatever the size of the store.

    Args:
        root: the store root.
        experiment: the experiment label.
        run_ids: the runs to read (default: every run of the experiment; empty: an empty frame).
        until, energy_per_item: as in ``from_events``.
        chunk: runs per read of the events.
    Returns:
        ``COLUMNS + RUN_COLUMNS`` (config: the run's JSON string); runs ordered by seed, then
        run_id, read-outs in the order of ``until``.
    Raises:
        MissingData: the experiment has none of the runs, or the store raises ``store.StoreError``
            (a corrupt or incomplete run, a bad store).
        ValueError: as in ``from_events``; at a run's full duration, ``delivered`` differs from the
            runs table's delivered_1 + delivered_2.
    """
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    if run_ids is not None and len(run_ids) == 0:
        return pd.DataFrame(columns=COLUMNS + RUN_COLUMNS)
    only = [("experiment", "==", experiment)]
    wanted = None if run_ids is None else list(dict.fromkeys(run_ids))
    try:
        runs = store.read(root, "runs", filters=only + ([("run_id", "in", wanted)] if wanted is not None else []),
                          columns=RUNS_COLUMNS, strict=True)
    except store.StoreError as e:
        raise MissingData(f"experiment '{experiment}' in {root}: {e}") from e
    missing = [] if wanted is None else sorted(set(wanted) - set(runs["run_id"]))
    if runs.empty or missing:
        what = (f"no runs of experiment '{experiment}'" if not missing else
                f"no run {', '.join(missing[:5])}{f' (and {len(missing) - 5} more)' if len(missing) > 5 else ''} "
                f"of experiment '{experiment}'")
        raise MissingData(f"store {root} has {what}; experiments present: {', '.join(experiments_in(root)) or 'none'}; "
                          f"make them with: python -m forage +experiment={experiment} -m 'seed=range(20)' "
                          f"store.root={root}")
    runs = runs.sort_values(["seed", "run_id"]).set_index("run_id")
    frames = []
    for i in range(0, len(runs), chunk):
        part = runs.iloc[i:i + chunk]
        try:
            events = store.read(root, "events", filters=only + [("run_id", "in", list(part.index)),
                                                                ("kind", "in", list(STAGE) + [FAIL])],
                                columns=EVENT_COLUMNS, strict=True)
        except store.StoreError as e:
            raise MissingData(f"experiment '{experiment}' in {root}: {e}") from e
        frames.append(from_events(events, part["n_steps"], part["dt"], until, energy_per_item))
    meta = runs[["seed", "n_robots", "config"]].assign(experiment=experiment)
    out = pd.concat(frames, ignore_index=True).join(meta, on="run_id")
    # At the full duration the events must count what the simulator counted: a cheap guard that
    # the definition of a delivery here is the simulator's.
    full = runs.loc[out["run_id"]]
    at_end = out["t"].to_numpy() == (full["n_steps"] * full["dt"]).to_numpy()
    counted = (full["delivered_1"] + full["delivered_2"]).to_numpy()
    off = at_end & (out["delivered"].to_numpy() != counted)
    if off.any():
        j = int(np.argmax(off))
        raise ValueError(f"experiment '{experiment}' run {out['run_id'].iat[j]}: {out['delivered'].iat[j]} delivering "
                         f"arrive events but delivered_1 + delivered_2 = {counted[j]} in the runs table")
    log.debug("efficiency: %d runs of %s read in %d chunk(s)", len(runs), experiment, len(frames))
    return out[COLUMNS + RUN_COLUMNS]


def read_dry(root, experiment: str, run_ids: Sequence[str], until: Sequence[float], chunk: int = 500) -> pd.DataFrame:
    """``dry_risk`` of the given runs of an experiment, from the store's ``nest`` table (strict
    reads, ``chunk`` runs at a time).

    Raises:
        MissingData: the store raises ``store.StoreError`` (no ``nest`` table, a corrupt or
            incomplete run), or a run has no nest samples (made before the nest's energy was
            recorded: delete and rerun it).
    """
    wanted = list(dict.fromkeys(run_ids))
    frames = []
    for i in range(0, len(wanted), chunk):
        part = wanted[i:i + chunk]
        try:
            nest = store.read(root, "nest", filters=[("experiment", "==", experiment), ("run_id", "in", part)],
                              columns=NEST_COLUMNS, strict=True)
        except store.StoreError as e:
            raise MissingData(f"the nest's energy of experiment '{experiment}' in {root}: {e}") from e
        missing = sorted(set(part) - set(nest["run_id"]))
        if missing:
            raise MissingData(f"store {root}: run(s) {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''} of "
                              f"experiment '{experiment}' have no nest samples (made before the nest's energy was "
                              f"recorded?): delete and rerun them")
        frames.append(dry_risk(nest, until))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=DRY_COLUMNS)


def with_energy(readouts: pd.DataFrame, costs: Costs, configs: Optional[pd.Series] = None,
                name: str = "energy") -> pd.DataFrame:
    """``readouts`` (``from_events`` or ``read``) with ``active_robot_seconds`` and ``name``, the nest's
    energy E(t) - E0 under ``costs`` (``forage.measures.energy``).

    Args:
        configs: each run's stored config (JSON string or dict) by run_id; default: the frame's
            ``config`` column (``read`` adds it).
    """
    if configs is None:
        if "config" not in readouts:
            raise ValueError("with_energy: give configs, or readouts with a config column (efficiency.read)")
        configs = readouts.drop_duplicates("run_id").set_index("run_id")["config"]
    out = readouts.copy()
    active = np.zeros(len(out))
    for run_id, rows in out.groupby("run_id", sort=False).indices.items():
        c = configs[run_id]
        c = json.loads(c) if isinstance(c, str) else c
        active[rows] = active_robot_seconds(c, out["t"].to_numpy(float)[rows])
    out["active_robot_seconds"] = active
    out[name] = nest_energy(out["delivered"], out["robot_seconds_out"], active, costs)
    return out


def windows(readouts: pd.DataFrame, extra: Sequence[str] = ()) -> pd.DataFrame:
    """Per run and window: the differences of ``from_events`` / ``read`` read-outs at its edges.

    Args:
        readouts: a frame of ``from_events`` or ``read`` with ``until`` = the windows' edges (``edges``),
            ascending, the first 0.
    Returns:
        ``WINDOW_COLUMNS``: one row per run and window [start, end) (read-out times; a window past a
        run's end is left out), ``delivered`` and the robot-seconds within it, ``efficiency`` and
        ``net_energy`` of the window (NaN efficiency without robot-seconds out), and the
        differences of each cumulative column named in ``extra`` (e.g. ``active_robot_seconds``
        and the energy of ``with_energy``) after them.
    """
    d = readouts.drop_duplicates(["run_id", "t"])     # edges past a run's end read out at its end
    by = d.groupby("run_id", sort=False)
    out = pd.DataFrame({"run_id": d["run_id"], "start": by["t"].shift(), "end": d["t"]})
    for c in ("delivered", "robot_seconds_out", "robot_seconds_searching", "robot_seconds_returning", *extra):
        out[c] = by[c].diff()
    out = out[out["start"].notna()].copy()
    out["delivered"] = out["delivered"].astype(np.int64)
    e = d.loc[out.index, "energy_per_item"].to_numpy(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out["efficiency"] = np.where(out["robot_seconds_out"] > 0, out["delivered"] / out["robot_seconds_out"], np.nan)
    out["net_energy"] = e * out["delivered"] - out["robot_seconds_out"]
    out["energy_per_item"] = e
    return out[WINDOW_COLUMNS + list(extra)].reset_index(drop=True)


def edges(duration: float, every: Optional[float] = None, config: Optional[dict] = None) -> list[float]:
    """The edges of the windows of ``windows``: 0, every, 2 every, ... up to ``duration``, or (``config``,
    a run's stored config) the times of its schedules' entries (docs/model.md sec. 7), or both."""
    if every is None and config is None:
        raise ValueError("edges: give every (seconds) or config (the phases of its schedules)")
    if every is not None and not every > 0:
        raise ValueError(f"edges: every must be > 0, got {every}")
    times = {0.0, float(duration)}
    if every is not None:
        times.update(float(t) for t in np.arange(0.0, duration, every))
    if config is not None:
        for part in (config.get("supply") or {}, config.get("swarm") or {}, config["algorithm"]["leave"]):
            times.update(float(t) for t, _ in part.get("schedule") or ())
    return sorted(t for t in times if t <= duration)
