"""Efficiency of foraging per run, measured in one place: robot-seconds outside the nest, items, energy.

Every study that weighs items against the robots' time (the baselines, the adaptation study)
reads these quantities from here, so they mean one thing everywhere. ``from_events`` works on
an events frame; ``read`` reads an experiment of the store, a bounded number of runs at a time.

**Trips.** A robot starts resting in the nest. A trip is ``leave`` at step s0; the robot searches
until the step s1 of its ``pickup_success`` or ``timeout`` (the event that makes it return;
``pickup_failure`` events during the search do not end it); it returns until ``arrive`` at step
s2. Per robot, in ``seq`` order, ``leave``, end of search, ``arrive`` follow each other in that
order, and steps never decrease; anything else raises ``ValueError`` naming the run, the robot,
the kind and the seq.

**Robots that fail and join** (``swarm.schedule``, docs/model.md sec. 7). Only robots part of the
swarm count. A robot that joins starts resting (its ``join`` event opens nothing); a robot that
``fail``s ends there: a trip open at its failure is cut at the failure's step (a search ends and its
return takes no time; a return ends), and the robot has no event after it.

**Read-outs.** At a read-out time t (seconds), everything is counted up to and including step
T = round(t / dt), t capped at the run's duration n_steps dt; the ``t`` column is T dt. A trip
still open at T is cut at T: per trip, searching = min(s1, T) - min(s0, T) and returning =
min(s2, T) - min(s1, T) steps (a missing s1 or s2 counts as after T), so steps outside =
s2 - s0 for a finished trip (arrive step minus leave step).

**Columns** (``COLUMNS``), one row per (run, read-out):

- ``robot_seconds_searching``, ``robot_seconds_returning``: the steps above summed over the
  run's trips, times dt; ``robot_seconds_out`` = searching + returning (exactly: it is their sum).
- ``delivered``: ``arrive`` events with ``object_type`` > 0 at step <= T (at the full duration,
  the runs table's delivered_1 + delivered_2).
- ``efficiency`` = delivered / robot_seconds_out in items per robot-second outside, the
  retrieving efficiency of Labella, Dorigo & Deneubourg (objects retrieved over the total time
  the robots spend out of the nest); NaN when robot_seconds_out is 0.
- ``net_energy`` = E delivered - robot_seconds_out (robot-seconds), E = ``energy_per_item``.

E (``ENERGY_PER_ITEM``) follows the energy convention of the ARGoS foraging example
(argos3-examples, ``experiments/foraging.argos``): a gain of 1000 per item and a cost of 1 per
walking robot per control step at 10 steps per second, i.e. 100 robot-seconds outside per item;
forage's control step is the same 0.1 s. net_energy > 0: the items repaid the time spent out.

**Windows** (``windows``, ``edges``). The same quantities per time window [a, b) of a run: the
differences of the read-outs at the window's edges, e.g. every 60 s, or the phases of a schedule
(``edges(..., config=...)``): the one way every study reads how the swarm responds to a change.

**The nest's risk of running dry** (``dry_risk``, ``read_dry``). Every run also records the
nest's energy E (docs/model.md sec. 6; store table ``nest``) at every trajectory sample
(``record.every``). At a read-out time u the window is the samples with 0 < t <= u, each standing
for the ``record.every`` seconds that end at it: ``dry_fraction`` is the share of those samples
with E <= 0 (the share of the window's time the nest is dry, at the resolution of the sampling
interval), ``first_dry_s`` the time of the first sample with E <= 0 (t = 0 included; NaN: never
dry up to u; the nest first ran dry in the interval that ends there), ``nest_energy`` E at the window's last sample,
``sample_s`` the run's sampling interval. This is the nest model's energy, not ``net_energy``:
with the nest's costs c_r (resting) and c_o (out) per robot-second and e per item,
E(t) = E0 - c_r N t + e delivered - (c_o - c_r) robot-seconds out (docs/analysis.md).
"""
from __future__ import annotations

import logging
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from forage import store

from ..base.events import delivering
from ..base.load import MissingData, experiments_in

log = logging.getLogger(__name__)

ENERGY_PER_ITEM = 100.0      # robot-seconds outside repaid by one item (ARGoS foraging example)
COLUMNS = ["run_id", "t", "delivered", "robot_seconds_out", "robot_seconds_searching",
           "robot_seconds_returning", "efficiency", "net_energy", "energy_per_item"]
RUN_COLUMNS = ["experiment", "seed", "n_robots", "config"]   # added by ``read``, after COLUMNS
# The stage of a trip each event kind opens: 0 searching, 1 returning, 2 resting in the nest.
STAGE = {"leave": 0, "pickup_success": 1, "timeout": 1, "arrive": 2}
FAIL = "fail"    # swarm.schedule: closes the trip open at it (module docstring)
EVENT_COLUMNS = ["run_id", "robot", "seq", "step", "kind", "object_type"]
RUNS_COLUMNS = ["run_id", "seed", "config", "n_steps", "dt", "n_robots", "delivered_1", "delivered_2"]
DRY_COLUMNS = ["run_id", "until", "nest_energy", "dry_fraction", "first_dry_s", "sample_s"]
NEST_COLUMNS = ["run_id", "t", "energy"]
WINDOW_COLUMNS = ["run_id", "start", "end", "delivered", "robot_seconds_out", "robot_seconds_searching",
                  "robot_seconds_returning", "efficiency", "net_energy", "energy_per_item"]


def from_events(events: pd.DataFrame, n_steps: pd.Series, dt: pd.Series,
                until: Optional[Sequence[float]] = None,
                energy_per_item: float = ENERGY_PER_ITEM) -> pd.DataFrame:
    """Efficiency of each run at each read-out time (``COLUMNS``), from its events.

    Args:
        events: run_id, robot, seq, step, kind, object_type (other kinds and columns ignored).
        n_steps, dt: per run, indexed by run_id; every run of the index gets rows, even without events.
        until: read-out times (s); None: each run's full duration n_steps dt.
        energy_per_item: E of ``net_energy``.
    Returns:
        R x K rows (runs in the order of ``n_steps``, then read-outs in the order of ``until``).
    Raises:
        ValueError: a robot's trip events out of order, events of a run not in ``n_steps``, a
            negative or non-finite read-out time.
    """
    runs = n_steps.index
    if not runs.is_unique:
        raise ValueError(f"n_steps: run ids not unique: {sorted(runs[runs.duplicated()].unique())[:5]}")
    if dt.reindex(runs).isna().any():
        raise ValueError(f"dt has no value for run(s) {list(runs[dt.reindex(runs).isna()])[:5]}")
    n = n_steps.to_numpy(np.int64)
    d = dt.reindex(runs).to_numpy(float)
    if until is None:
        T = n[:, None]
    else:
        u = np.asarray(until, float).ravel()
        if not np.isfinite(u).all() or (u < 0).any():
            raise ValueError(f"until: read-out times must be finite and >= 0, got {list(u)}")
        T = np.minimum(np.rint(u[None, :] / d[:, None]).astype(np.int64), n[:, None])
    K = T.shape[1]

    # Strings factorised once and their few distinct values looked up: a store's events are ~10^8 rows.
    kinds, names = pd.factorize(events["kind"])
    # -1 for the other kinds; appended last, it is also what code -1 (a missing kind) picks.
    stage_of = np.append(pd.Series(STAGE).reindex(names).fillna(-1).to_numpy(np.int64), -1)
    keep = stage_of[kinds] >= 0
    ev = events[keep]
    stage = stage_of[kinds[keep]]
    if FAIL in names:
        ev, stage = _close_at_failures(ev, stage, events[kinds == names.get_loc(FAIL)])
    ids, id_names = pd.factorize(ev["run_id"])
    if (runs.get_indexer(id_names) < 0).any():
        raise ValueError(f"events of run(s) not in n_steps: {sorted(id_names[runs.get_indexer(id_names) < 0])[:5]}")
    run = runs.get_indexer(id_names).astype(np.int64)[ids] if len(ids) else np.zeros(0, np.int64)
    step = ev["step"].to_numpy(np.int64)
    _check_trips(ev, run, stage, step)

    # G_k(T) = sum over the events opening stage k at step <= T of (T - step). A trip has one event
    # per stage, in order (checked above), and an event after T adds nothing, so summed over trips
    # min(s1, T) - min(s0, T) = G_0 - G_1 and min(s2, T) - min(s1, T) = G_1 - G_2: no event needs
    # pairing with its trip.
    qrun, qT = np.repeat(np.arange(len(runs)), K), T.ravel()
    G = []
    for k in range(3):
        count, total = _up_to(run[stage == k], step[stage == k], qrun, qT)
        G.append(qT * count - total)
    arrived = delivering(ev).fillna(False).to_numpy(bool)
    delivered, _ = _up_to(run[arrived], step[arrived], qrun, qT)

    dq = np.repeat(d, K)
    searching = (G[0] - G[1]) * dq
    returning = (G[1] - G[2]) * dq
    out = searching + returning
    with np.errstate(divide="ignore", invalid="ignore"):
        eff = np.where(out > 0, delivered / out, np.nan)
    return pd.DataFrame({
        "run_id": np.repeat(runs.to_numpy(), K), "t": qT * dq, "delivered": delivered.astype(np.int64),
        "robot_seconds_out": out, "robot_seconds_searching": searching, "robot_seconds_returning": returning,
        "efficiency": eff, "net_energy": energy_per_item * delivered - out,
        "energy_per_item": float(energy_per_item),
    }, columns=COLUMNS)


def _close_at_failures(ev: pd.DataFrame, stage: np.ndarray, fails: pd.DataFrame):
    """The trip events with, for each ``fail`` of a robot out, the events that end its trip at the
    failure's step: a searching robot's end of search and arrival, a returning robot's arrival (a
    failed robot has no later event, so its trip events so far say where it is)."""
    so_far = ev.groupby(["run_id", "robot"]).size()
    at = so_far.reindex(pd.MultiIndex.from_frame(fails[["run_id", "robot"]])).fillna(0).to_numpy(np.int64) % 3
    rows, stages = [ev], [stage]                        # at: 0 resting, 1 searching, 2 returning
    for k, needs in ((1, at == 1), (2, at >= 1)):       # an end of search before the arrival
        rows.append(fails[needs].assign(object_type=0)[list(ev.columns)])
        stages.append(np.full(int(needs.sum()), k, np.int64))
    return pd.concat(rows, ignore_index=True), np.concatenate(stages)


def windows(readouts: pd.DataFrame) -> pd.DataFrame:
    """Per run and window: the differences of ``from_events`` / ``read`` read-outs at its edges.

    Args:
        readouts: a frame of ``from_events`` or ``read`` with ``until`` = the windows' edges (``edges``),
            ascending, the first 0.
    Returns:
        ``WINDOW_COLUMNS``: one row per run and window [start, end) (read-out times; a window past a
        run's end is left out), ``delivered`` and the robot-seconds within it, ``efficiency`` and
        ``net_energy`` of the window (NaN efficiency without robot-seconds out).
    """
    d = readouts.drop_duplicates(["run_id", "t"])     # edges past a run's end read out at its end
    by = d.groupby("run_id", sort=False)
    out = pd.DataFrame({"run_id": d["run_id"], "start": by["t"].shift(), "end": d["t"]})
    for c in ("delivered", "robot_seconds_out", "robot_seconds_searching", "robot_seconds_returning"):
        out[c] = by[c].diff()
    out = out[out["start"].notna()].copy()
    out["delivered"] = out["delivered"].astype(np.int64)
    e = d.loc[out.index, "energy_per_item"].to_numpy(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out["efficiency"] = np.where(out["robot_seconds_out"] > 0, out["delivered"] / out["robot_seconds_out"], np.nan)
    out["net_energy"] = e * out["delivered"] - out["robot_seconds_out"]
    out["energy_per_item"] = e
    return out[WINDOW_COLUMNS].reset_index(drop=True)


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


def _check_trips(ev: pd.DataFrame, run: np.ndarray, stage: np.ndarray, step: np.ndarray) -> None:
    """Raise ValueError at the first event (by run, robot, seq) that breaks a robot's trip order."""
    if not len(ev):
        return
    robot, seq = ev["robot"].to_numpy(np.int64), ev["seq"].to_numpy(np.int64)
    lo_b, lo_s = int(robot.min()), int(seq.min())
    nb, ns = int(robot.max()) - lo_b + 1, int(seq.max()) - lo_s + 1
    if (int(run.max()) + 1) * nb * ns < 2 ** 62:
        # One int64 key sorts ~4x faster than np.lexsort of the three columns.
        order = np.argsort((run * nb + robot - lo_b) * ns + seq - lo_s, kind="stable")
    else:
        order = np.lexsort((seq, robot, run))
    r, b, s = run[order], robot[order], step[order]
    i = np.arange(len(order))
    first = np.ones(len(order), bool)
    first[1:] = (r[1:] != r[:-1]) | (b[1:] != b[:-1])
    # A robot starts resting, so its j-th event (from 0) must open stage j mod 3.
    position = (i - np.maximum.accumulate(np.where(first, i, 0))) % 3
    broken = stage[order] != position
    back = np.zeros(len(order), bool)
    back[1:] = ~first[1:] & (s[1:] < s[:-1])
    bad = broken | back
    if bad.any():
        j = int(np.argmax(bad))
        row = ev.iloc[order[j]]
        why = ("breaks the alternation leave, pickup_success or timeout, arrive (a robot starts in the nest)"
               if broken[j] else f"at step {row.step} comes before the step of the robot's previous event")
        raise ValueError(f"run {row.run_id} robot {row.robot}: {row.kind} at seq {row.seq} {why}")


def _up_to(run: np.ndarray, step: np.ndarray, qrun: np.ndarray, qT: np.ndarray):
    """Per query i: how many points (run, step) have run qrun[i] and step <= qT[i], and their steps' sum."""
    lo = min(0, int(step.min())) if step.size else 0
    width = max(int(step.max()) if step.size else 0, int(qT.max()) if qT.size else 0) - lo + 1
    key = run * width + (step - lo)          # sorts by run, then step
    order = np.argsort(key, kind="stable")
    key = key[order]
    csum = np.concatenate([[0], np.cumsum(step[order])])
    start = np.searchsorted(key, qrun * width, side="left")
    end = np.searchsorted(key, qrun * width + (qT - lo), side="right")
    return end - start, csum[end] - csum[start]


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


def dry_risk(nest: pd.DataFrame, until: Sequence[float]) -> pd.DataFrame:
    """The nest's risk of running dry in each run's window [0, u] for each read-out time u.

    Args:
        nest: run_id, t, energy: the samples of the store's ``nest`` table (other columns ignored),
            each run's including t = 0.
        until: read-out times (s); a time past a run's last sample is its whole run.
    Returns:
        ``DRY_COLUMNS``, runs in order of first appearance, then read-outs in the order of
        ``until`` (module docstring). A window without a sample after t = 0 has NaN throughout.
    Raises:
        ValueError: a non-finite energy or time, a run's sample times not strictly increasing
            or without t = 0, a negative or non-finite read-out time.
    """
    u = np.asarray(until, float).ravel()
    if not np.isfinite(u).all() or (u < 0).any():
        raise ValueError(f"until: read-out times must be finite and >= 0, got {list(u)}")
    d = nest[NEST_COLUMNS].copy()
    bad = ~(np.isfinite(d["t"].to_numpy(float)) & np.isfinite(d["energy"].to_numpy(float)))
    if bad.any():
        r = d[bad].iloc[0]
        raise ValueError(f"run {r.run_id}: non-finite nest sample (t {r.t}, energy {r.energy})")
    runs = pd.Index(pd.unique(d["run_id"]))
    d["_run"] = runs.get_indexer(d["run_id"])
    d = d.sort_values(["_run", "t"], kind="stable")
    by = d.groupby("_run", sort=True)
    step = by["t"].diff()
    broken = (step <= 0) | (step.isna() & (d["t"] != 0))
    if broken.any():
        raise ValueError(f"run {d.loc[broken.idxmax(), 'run_id']}: nest sample times must start at 0 and increase strictly")
    sample_s = step.groupby(d["_run"]).median().reindex(range(len(runs)))
    d["dry"] = d["energy"] <= 0
    frames = []
    for k, ui in enumerate(u):
        w = d[(d["t"] > 0) & (d["t"] <= ui + 1e-9)].groupby("_run", sort=True)
        frames.append(pd.DataFrame({
            "run_id": runs, "until": ui, "_run": np.arange(len(runs)), "_k": k,
            "nest_energy": w["energy"].last().reindex(range(len(runs))).to_numpy(),
            "dry_fraction": w["dry"].mean().reindex(range(len(runs))).to_numpy(float),
            "first_dry_s": d[d["dry"] & (d["t"] <= ui + 1e-9)].groupby("_run")["t"].min().reindex(range(len(runs))).to_numpy(),
            "sample_s": sample_s.to_numpy()}))
    if not frames:
        return pd.DataFrame(columns=DRY_COLUMNS)
    out = pd.concat(frames, ignore_index=True).sort_values(["_run", "_k"], kind="stable")
    return out[DRY_COLUMNS].reset_index(drop=True)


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
