"""Loading one experiment of the results store into DataFrames (no simulator import).

``load(root, name)`` reads the five tables of ``forage.store`` for one experiment, keeps only
the runs the store marks complete, checks that every run shares one model configuration
(apart from the seed) and returns an ``Experiment``. Rows are ordered by seed, then by their
natural order (robot; event ``seq``; sampled ``step`` and robot; object log order).

A store without the experiment, or with incomplete or corrupt runs or mixed configurations,
raises ``MissingData`` naming what is missing (a run is complete when ``forage.store.run_status``
says so; a run with some tables written and others not counts as incomplete, one whose files fail
their checksums as corrupt, naming the file): a pipeline never turns a bad store into a plausible
figure. ``skip_corrupt=True`` leaves the corrupt runs out instead, with a warning naming each run
and file.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from forage import store

from . import nested
from .events import delivering

log = logging.getLogger(__name__)


class MissingData(RuntimeError):
    """The store lacks what an analysis needs; the message says what and where."""


@dataclass(frozen=True)
class Experiment:
    """All complete runs of one experiment. DataFrames, one row per run / robot / event / sample."""

    name: str
    config: dict                # the resolved model config shared by the runs (``seed`` dropped)
    runs: pd.DataFrame          # (R rows) ordered by seed
    robots: pd.DataFrame        # (R * N rows)
    events: pd.DataFrame
    trajectories: pd.DataFrame
    objects: pd.DataFrame

    @property
    def algorithm(self) -> str:
        return self.config["algorithm"]["name"]

    @property
    def modified(self) -> bool:
        return self.algorithm == "modified"

    @property
    def n_runs(self) -> int:
        return len(self.runs)

    @property
    def n_robots(self) -> int:
        return int(self.config["swarm"]["robots"])

    @property
    def seeds(self) -> list[int]:
        return [int(s) for s in self.runs["seed"]]

    @property
    def leave(self) -> dict:
        """P1 rule: p_initial, p_min, p_max, delta (Tables IV, VIII); the rule's name is ``leave_rule``."""
        lv = self.config["algorithm"]["leave"]
        return {k: float(lv[k]) for k in ("p_initial", "p_min", "p_max", "delta")}

    @property
    def leave_rule(self) -> str:
        """The learning rule of P1 (forage.rules; ``vdr`` for stores written before rules were plug-ins)."""
        return self.config["algorithm"]["leave"].get("rule", "vdr")

    def pickup(self, k: int) -> dict:
        """P_obj-k rule (Table IX); each value may be one number or one per type."""
        pk = self.config["algorithm"]["pickup"]
        if pk is None:
            raise MissingData(f"experiment {self.name}: algorithm {self.algorithm} has no pick-up rule")
        one = lambda v: float(v[k - 1]) if isinstance(v, (list, tuple)) else float(v)
        return {key: one(pk[key]) for key in ("p_initial", "p_min", "p_max", "delta")}

    @property
    def pickup_update(self) -> str:
        return self.config["algorithm"]["pickup"]["update"]

    def until(self, t: float) -> "Experiment":
        """The same runs stopped at time ``t``: what runs of duration ``t`` would have stored.

        A trial's state at step k never depends on what comes after it (per-step random streams,
        docs/model.md sec. 4), so the runs of duration t are the first t / dt steps of these:
        ``*_final`` are the trajectory samples at step n = t / dt (taken after that step), events,
        samples and object-log rows are those up to step n, ``trips``, ``successes`` and
        ``failures`` count the ``leave``, delivering ``arrive`` and ``timeout`` events up to n,
        ``delivered_k`` the delivering arrivals of type k, and the config's ``timing.duration``
        is t. tests/test_regime.py checks it against runs of duration t.

        Raises:
            MissingData: t is not a multiple of the runs' record.every or exceeds their duration.
        """
        tm, every = self.config["timing"], float(self.config["record"]["every"])
        n, n_every = round(t / tm["dt"]), round(every / tm["dt"])
        if t > tm["duration"] + 1e-9 or n % n_every or abs(n * tm["dt"] - t) > 1e-6 * max(1.0, t):
            raise MissingData(f"experiment {self.name}: t = {t:g} s is not sampled (duration {tm['duration']:g} s, "
                              f"record.every {every:g} s, dt {tm['dt']:g} s)")
        ev = self.events[self.events["step"] <= n]
        tr = self.trajectories[self.trajectories["step"] <= n]
        at = tr[tr["step"] == n].set_index(["run_id", "robot"])
        key = pd.MultiIndex.from_frame(self.robots[["run_id", "robot"]])
        # The robots table's robots (under swarm.schedule only those ever active, docs/model.md sec. 7).
        if not key.isin(at.index).all():
            raise MissingData(f"experiment {self.name}: {int((~key.isin(at.index)).sum())} robot(s) have no sample at t = {t:g} s")
        robots = self.robots.copy()
        for q in ("p1", "pobj1", "pobj2"):
            robots[f"{q}_final"] = at[q].reindex(key).to_numpy()
        delivers = delivering(ev)
        for col, m in (("trips", ev["kind"] == "leave"), ("successes", delivers), ("failures", ev["kind"] == "timeout")):
            robots[col] = ev[m].groupby(["run_id", "robot"]).size().reindex(key, fill_value=0).to_numpy()
        runs = self.runs.copy()
        runs["n_steps"] = n
        for k in (1, 2):
            per_run = ev[delivers & (ev["object_type"] == k)].groupby("run_id").size()
            runs[f"delivered_{k}"] = per_run.reindex(runs["run_id"], fill_value=0).to_numpy()
        config = nested.copy(self.config)
        config["timing"]["duration"] = float(t)
        return Experiment(self.name, config, runs, robots, ev.reset_index(drop=True), tr.reset_index(drop=True),
                          self.objects[self.objects["step"] <= n].reset_index(drop=True))


def experiments_in(root) -> list[str]:
    """Names of the experiments with at least one ``runs`` file in the store."""
    base = Path(root) / "runs"
    return sorted(p.name.split("=", 1)[1] for p in base.glob("experiment=*") if any(p.glob("*.parquet")))


def _read(root, table: str, name: str, run_ids: list[str]) -> pd.DataFrame:
    """The rows of ``run_ids``; any of them failing its checks now is an error, not a gap."""
    try:
        df = store.read(root, table, filters=[("experiment", "==", name), ("run_id", "in", run_ids)], strict=True)
    except store.StoreError as e:
        raise MissingData(f"experiment '{name}': {e}") from e
    return df.reset_index(drop=True)


def complete_run_ids(root, name: str, skip_corrupt: bool = False, run_ids=None) -> list[str]:
    """The run ids of ``name`` (of ``run_ids`` only, if given) that the store marks complete: the
    one run-status check of every reader of the store.

    Raises:
        MissingData: no store at ``root``; an incomplete run, or (unless ``skip_corrupt``, which
            leaves them out with a warning) a corrupt one, among them.
    """
    root = Path(root)
    if not (root / "runs").exists():
        raise MissingData(f"no results store at {root} (no {root / 'runs'} folder)")
    status = {rid: s for (_, rid), s in store.status(root, name).items()}
    if run_ids is not None:
        status = {rid: status.get(rid, "missing") for rid in run_ids}
    corrupt = [f"{rid} ({store.run_problems(root, name, rid)[0]})" for rid, s in status.items() if s == "corrupt"]
    if corrupt and not skip_corrupt:
        raise MissingData(f"experiment '{name}' in {root}: {len(corrupt)} corrupt run(s): {'; '.join(corrupt[:5])}"
                          f"{' ...' if len(corrupt) > 5 else ''}; move them aside with: python -m forage.store verify "
                          f"--repair {root}, then rerun the sweep; or leave them out with --skip-corrupt")
    if corrupt:
        log.warning("experiment %s in %s: %d corrupt run(s) left out: %s", name, root, len(corrupt), "; ".join(corrupt))
    bad = [rid for rid, s in status.items() if s not in ("complete", "corrupt")]
    if bad:
        raise MissingData(f"experiment '{name}' in {root}: {len(bad)} incomplete run(s): {', '.join(bad[:5])}"
                          f"{' ...' if len(bad) > 5 else ''}; check with: python -m forage.store verify {root}, "
                          f"then rerun the sweep (complete runs are skipped)")
    return [rid for rid, s in status.items() if s == "complete"]


def _complete_runs(root, name: str, skip_corrupt: bool) -> pd.DataFrame:
    """The ``runs`` rows of every complete run of ``name`` (see ``load`` for what raises)."""
    root = Path(root)
    runs = _read(root, "runs", name, complete_run_ids(root, name, skip_corrupt))
    if runs.empty:
        have = experiments_in(root)
        raise MissingData(
            f"store {root} has no runs of experiment '{name}' (nothing under {root / 'runs' / f'experiment={name}'}); "
            f"experiments present: {', '.join(have) or 'none'}; make them with: "
            f"python -m forage +experiment={name} -m 'seed=range(20)' store.root={root}")
    return runs


def _model_config(run_config: str) -> dict:
    c = json.loads(run_config)
    c.pop("seed", None)
    return c


def _ordered(runs: pd.DataFrame, tables: dict[str, pd.DataFrame], name: str, config: dict) -> Experiment:
    """An Experiment of ``runs`` (one configuration), every table ordered by seed, then naturally."""
    if runs["seed"].duplicated().any():
        raise MissingData(f"experiment '{name}' has several runs with one seed and one configuration")
    runs = runs.sort_values("seed", kind="stable").reset_index(drop=True)
    order = pd.Index(runs["run_id"])

    def ordered(df: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
        run = order.get_indexer(df["run_id"])
        df = df[run >= 0]
        df = df.assign(_run=run[run >= 0], _row=df.groupby("run_id", sort=False).cumcount())
        return df.sort_values(["_run"] + keys + ["_row"], kind="stable").drop(columns=["_run", "_row"]).reset_index(drop=True)

    keys = {"robots": ["robot"], "events": ["seq"], "trajectories": ["step", "robot"], "objects": ["step"]}
    return Experiment(name, config, runs, *(ordered(tables[t], keys[t]) for t in ("robots", "events", "trajectories", "objects")))


def _tables(root, name: str, ids: list[str]) -> dict[str, pd.DataFrame]:
    return {t: _read(root, t, name, ids) for t in ("robots", "events", "trajectories", "objects")}


def load(root, name: str, skip_corrupt: bool = False) -> Experiment:
    """Read every complete run of experiment ``name`` from the store at ``root``.

    Args:
        skip_corrupt: leave out the runs whose files fail their checks (warning naming each
            run and file) instead of raising.
    Raises:
        MissingData: no store, no runs of ``name``, an incomplete or (unless ``skip_corrupt``)
            corrupt run, or runs whose model configurations differ (other than in the seed).
    """
    runs = _complete_runs(root, name, skip_corrupt)
    configs = [_model_config(c) for c in runs["config"]]
    diff = sorted({k for c in configs[1:] for k in nested.differences(configs[0], c)})
    if diff:
        raise MissingData(f"experiment '{name}' in {root} mixes model configurations (they differ in {', '.join(diff)}); "
                          f"pooling them would mix experiments: use one store or experiment name per configuration")
    exp = _ordered(runs, _tables(root, name, list(runs["run_id"])), name, configs[0])
    log.info("experiment %s: %d runs, %d robots, %d events, %d samples, %d object-log rows", name, exp.n_runs,
             len(exp.robots), len(exp.events), len(exp.trajectories), len(exp.objects))
    return exp


@dataclass(frozen=True)
class Cell:
    """One configuration of a design experiment, not read yet: its config and its runs' rows.

    ``load()`` reads its runs' tables (only those files), so a study can hold every cell of a
    store and keep one cell's rows in memory at a time.
    """

    root: Path
    name: str
    config: dict
    runs: pd.DataFrame

    def load(self) -> Experiment:
        return _ordered(self.runs, _tables(self.root, self.name, list(self.runs["run_id"])), self.name, self.config)


def cell_list(root, name: str, skip_corrupt: bool = False) -> list[Cell]:
    """Every configuration of experiment ``name`` as a ``Cell`` (the runs that differ only in the
    seed), for experiments that sweep a design (``pipelines.regime``), in the order of their
    configurations' canonical JSON. Only the ``runs`` table is read.

    Raises ``MissingData`` as ``load`` does, except that configurations may differ.
    """
    runs = _complete_runs(root, name, skip_corrupt)
    keys = pd.Series([json.dumps(_model_config(c), sort_keys=True) for c in runs["config"]])
    cell, configs = pd.factorize(keys, sort=True)          # each run's cell, the cells' configs
    out = [Cell(Path(root), name, json.loads(key), runs[cell == i].reset_index(drop=True)) for i, key in enumerate(configs)]
    log.info("experiment %s: %d cells, %d runs", name, len(out), len(runs))
    return out


def cells(root, name: str, skip_corrupt: bool = False) -> list[Experiment]:
    """``cell_list`` with every cell read (all of them in memory: small designs and tests)."""
    return [c.load() for c in cell_list(root, name, skip_corrupt)]
