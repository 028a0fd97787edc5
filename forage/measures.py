"""Per-run measures of foraging, below both the tuner and the studies: items, robot-seconds outside
the nest, efficiency, net energy, and the nest's energy and dry share, in numpy and pandas.

Every study that weighs items against the robots' time (the baselines, the adaptation study,
through ``pipelines.analyses.efficiency``) and the tuner (``hydra/sweeper=tune``, forage/tune/)
read these quantities from here, so they mean one thing everywhere. ``from_events`` works on an
events frame, ``dry_risk`` on the nest's samples; ``per_run`` reads the runs a caller names from
the store and returns one value each, and ``Run`` gives a user's objective function one run's
tables. Everything is computed from the store, so a run read back is scored exactly as a run just
written.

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

**The nest's risk of running dry** (``dry_risk``; ``pipelines.analyses.efficiency.read_dry``). Every run records the
nest's energy E (docs/model.md sec. 6; store table ``nest``) at every trajectory sample
(``record.every``). At a read-out time u the window is the samples with 0 < t <= u, each standing
for the ``record.every`` seconds that end at it: ``dry_fraction`` is the share of those samples
with E <= 0 (the share of the window's time the nest is dry, at the resolution of the sampling
interval), ``first_dry_s`` the time of the first sample with E <= 0 (t = 0 included; NaN: never
dry up to u; the nest first ran dry in the interval that ends there), ``nest_energy`` E at the window's last sample,
``sample_s`` the run's sampling interval. This is the nest model's energy, not ``net_energy``:
with the nest's costs c_r (resting) and c_o (out) per robot-second and e per item,
E(t) = E0 - c_r N t + e delivered - (c_o - c_r) robot-seconds out (docs/analysis.md).

**One energy accounting** (``Costs``, ``ACCOUNTINGS``, ``energy``; docs/analysis.md, "One energy
accounting"). The nest's energy is the one measure of what an allocation earns: e per item
delivered, c_r per robot-second resting and c_o per robot-second out, relative to its start,
E(T) - E0 = e delivered - c_o out - c_r (active - out), with ``active`` the robot-seconds of the
robots part of the swarm up to T (``active_robot_seconds``: the group and its schedule, counted
as the nest counts them, step by step). For an allocation that does not read the nest (every
rule but ``algorithm=threshold``) this is a function of the event log under any costs, so one
stored run serves every accounting; a threshold swarm reads its nest, so its runs are made with
the accounting's costs in ``nest``. From the event log the out time of a robot still out at T
is one control step shorter than the nest's (the nest charges from the step a robot leaves in),
the same bound as in docs/analysis.md. ``net_energy`` with E = e / c_o is this energy at
c_r = 0, times 1/c_o: ``ACCOUNTINGS["no_resting_cost"]`` keeps the net energy's ranking.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import pandas as pd

from . import store
from .config import change_step

ENERGY_PER_ITEM = 100.0      # robot-seconds outside repaid by one item (ARGoS foraging example)
COLUMNS = ["run_id", "t", "delivered", "robot_seconds_out", "robot_seconds_searching",
           "robot_seconds_returning", "efficiency", "net_energy", "energy_per_item"]
# The stage of a trip each event kind opens: 0 searching, 1 returning, 2 resting in the nest.
STAGE = {"leave": 0, "pickup_success": 1, "timeout": 1, "arrive": 2}
FAIL = "fail"    # swarm.schedule: closes the trip open at it (module docstring)
EVENT_COLUMNS = ["run_id", "robot", "seq", "step", "kind", "object_type"]
DRY_COLUMNS = ["run_id", "until", "nest_energy", "dry_fraction", "first_dry_s", "sample_s"]
NEST_COLUMNS = ["run_id", "t", "energy"]


@dataclass(frozen=True)
class Costs:
    """The nest's accounting (docs/model.md sec. 6.1): ``energy_per_item`` e per item delivered,
    ``cost_resting`` c_r per robot-second in the nest, ``cost_out`` c_o per robot-second out."""

    energy_per_item: float
    cost_resting: float
    cost_out: float

    def nest_overrides(self) -> list[str]:
        """The command-line overrides that give a run's nest these costs (for ``algorithm=threshold``,
        whose stimulus is this energy)."""
        return [f"nest.energy_per_item={self.energy_per_item!r}", f"nest.cost_resting={self.cost_resting!r}",
                f"nest.cost_out={self.cost_out!r}"]


# The studies' two accountings (docs/analysis.md, "One energy accounting"): an item repays 100
# robot-seconds out (E = ENERGY_PER_ITEM, so the first keeps the net energy's ranking), and
# resting costs nothing or a quarter of being out (the nest default's ratio, 0.005 / 0.02).
ACCOUNTINGS = {"no_resting_cost": Costs(1.0, 0.0, 1.0 / ENERGY_PER_ITEM),
               "resting_cost": Costs(1.0, 0.25 / ENERGY_PER_ITEM, 1.0 / ENERGY_PER_ITEM)}


def active_robot_seconds(config: dict, t) -> np.ndarray:
    """Robot-seconds of the robots part of the swarm from the start up to each read-out time ``t``
    (s), as the nest charges them: steps 1..T with T = round(t / dt) capped at the run's steps,
    a robot costed in the step it fails in and from the step after it joins (docs/model.md sec. 7).

    Args:
        config: a run's stored config (``model_dict``: swarm.robots, swarm.schedule, timing).
        t: read-out times in seconds.
    """
    tm = config["timing"]
    dt = float(tm["dt"])
    n_steps = int(round(float(tm["duration"]) / dt))
    T = np.minimum(np.rint(np.asarray(t, float) / dt).astype(np.int64), n_steps)
    schedule = (config.get("swarm") or {}).get("schedule") or [[0.0, config["swarm"]["robots"]]]
    starts = [change_step(float(ti), dt) for ti, _ in schedule] + [np.iinfo(np.int64).max]
    steps = np.zeros(T.shape, np.int64)
    for (_, n), a, b in zip(schedule, starts[:-1], starts[1:]):
        steps += int(n) * np.clip(np.minimum(T, b) - a, 0, None)
    return steps * dt


def energy(delivered, robot_seconds_out, active_seconds, costs: Costs):
    """E(T) - E0 of the nest under ``costs`` (module docstring): e delivered - c_o out - c_r (active - out)."""
    out = np.asarray(robot_seconds_out, float)
    return (costs.energy_per_item * np.asarray(delivered, float) - costs.cost_out * out
            - costs.cost_resting * (np.asarray(active_seconds, float) - out))


def delivering(events: pd.DataFrame) -> pd.Series:
    """The deliveries: ``arrive`` events that carry an object (``object_type`` > 0)."""
    return (events["kind"] == "arrive") & (events["object_type"] > 0)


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




# ---------------------------------------------------------------------------------------------
# One value per run, read from the store.

# The per-run quantities a tuning may optimise, and the direction that is better by default.
QUANTITIES = {"net_energy": "maximize", "efficiency": "maximize", "delivered": "maximize",
              "robot_seconds_out": "minimize", "nest_energy": "maximize", "dry_fraction": "minimize"}
NEST_QUANTITIES = ("nest_energy", "dry_fraction")


def per_run(root, experiment: str, run_ids: Sequence[str], quantity: str, until: Optional[float] = None,
            energy_per_item: float = ENERGY_PER_ITEM) -> pd.Series:
    """One quantity of ``QUANTITIES`` per run, read from the store at a read-out time.

    Args:
        root: the store root.
        experiment: the runs' experiment label.
        run_ids: the runs (each complete in the store).
        quantity: a key of ``QUANTITIES``; ``nest_energy`` is the nest's energy at the window's
            last sample and ``dry_fraction`` the share of the window's samples with the nest dry
            (``dry_risk``); the others are ``from_events``' columns.
        until: the read-out time (s); None: each run's full duration.
        energy_per_item: E of ``net_energy``.
    Returns:
        the values indexed by run_id, in the order of ``run_ids``.
    Raises:
        ValueError: an unknown quantity, a run missing from the store.
        store.StoreError: a run incomplete or corrupt (strict reads).
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"unknown quantity {quantity!r}; valid: {', '.join(QUANTITIES)}")
    ids = list(dict.fromkeys(run_ids))
    if not ids:
        return pd.Series(dtype=float, name=quantity)
    only = [("experiment", "==", experiment), ("run_id", "in", ids)]
    runs = store.read(root, "runs", filters=only, columns=["run_id", "n_steps", "dt"], strict=True)
    missing = sorted(set(ids) - set(runs["run_id"]))
    if missing:
        raise ValueError(f"store {root}: no complete run {', '.join(missing[:3])} of experiment '{experiment}'")
    runs = runs.set_index("run_id").loc[ids]
    if quantity in NEST_QUANTITIES:
        nest = store.read(root, "nest", filters=only, columns=NEST_COLUMNS, strict=True)
        end = float((runs["n_steps"] * runs["dt"]).max())
        dry = dry_risk(nest, [end if until is None else float(until)]).set_index("run_id")
        if set(ids) - set(dry.index):
            raise ValueError(f"store {root}: run(s) of experiment '{experiment}' without nest samples")
        return dry.loc[ids, quantity].astype(float).rename(quantity)
    events = store.read(root, "events", filters=only + [("kind", "in", list(STAGE) + [FAIL])], columns=EVENT_COLUMNS,
                        strict=True)
    out = from_events(events, runs["n_steps"], runs["dt"], None if until is None else [float(until)],
                      energy_per_item)
    return out.set_index("run_id")[quantity].astype(float).rename(quantity)


@dataclass
class Run:
    """One stored run as a user's objective function sees it: its identity, its cell of a tuning
    (the cell's overrides, "" without cells), its config and, read on demand, its tables."""

    root: str
    experiment: str
    run_id: str
    seed: int
    cell: str = ""

    @property
    def config(self) -> dict:
        """The run's stored config (``model_dict``: the model's parameters, as in the runs table)."""
        row = self.table("runs")
        return json.loads(row["config"].iat[0])

    def table(self, name: str, columns: Optional[list] = None) -> pd.DataFrame:
        """This run's rows of a store table (runs, robots, events, trajectories, objects, nest)."""
        return store.read(self.root, name, filters=[("experiment", "==", self.experiment),
                                                    ("run_id", "==", self.run_id)], columns=columns, strict=True)
