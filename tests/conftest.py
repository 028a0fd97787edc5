"""Shared fixtures: configs composed from the real ``conf/``, observed rollouts, a small store, the CLI.

Configs are composed by ``forage.composition.compose`` from the package's own ``conf/`` (the same files the
CLI reads), so tests use the public override keys (``timing.duration=30``, ...). Rollouts and the
store are built once per session and shared, to keep the suite quick on a 2-core machine.
"""
from __future__ import annotations

import functools
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from forage import composition, runs, store, trial
from forage.config import ForageConfig, from_dict, validate
from forage.model import Model

REPO = Path(__file__).resolve().parents[1]

# Short runs for tests that do not need the paper's durations (both multiples of timing.dt=0.1).
SHORT = ("timing.duration=30", "timing.search_time=10")


def compose_config(*overrides: str) -> ForageConfig:
    """The validated ForageConfig the CLI would build from these overrides (a fresh object)."""
    return from_dict(composition.compose(*overrides))


def assert_same_record(a: trial.TrialRecord, b: trial.TrialRecord, what: str = "") -> None:
    """Two trial records equal: seed, steps, deliveries and every column of every data table of
    the store (``store.HASHED``: robots, events, trajectories, objects, nest), names, dtypes and
    values (NaN equal to NaN). A table missing from either record is a difference."""
    where = f"{what}: " if what else ""
    assert (a.seed, a.n_steps, a.delivered) == (b.seed, b.n_steps, b.delivered), f"{where}seed, steps, deliveries"
    for table in store.HASHED:
        ta, tb = getattr(a, table), getattr(b, table)
        assert ta is not None and tb is not None, f"{where}{table} missing"
        assert list(ta) == list(tb), f"{where}{table} columns"
        for col in ta:
            x, y = np.asarray(ta[col]), np.asarray(tb[col])
            assert x.dtype == y.dtype, f"{where}{table}.{col} dtype {x.dtype} != {y.dtype}"
            assert x.shape == y.shape, f"{where}{table}.{col} shape {x.shape} != {y.shape}"
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{where}{table}.{col} differs"


@pytest.fixture(name="compose", scope="session")
def compose_fixture():
    """``compose(*overrides) -> ForageConfig`` from the real conf/ (e.g. ``"+experiment=set2"``)."""
    return compose_config


@pytest.fixture(scope="session")
def repo() -> Path:
    """The repository root, from this file's location (CI runs from a fresh clone elsewhere)."""
    return REPO


# ---------------------------------------------------------------------------------------------
# Observed rollouts: trial.run with an observer that snapshots the state after every step.


@dataclass
class Rollout:
    """Snapshots after steps 1..T of B trials (T = model.n_steps).

    pos: (T, B, N, 2); phase, carrying, carried, assigned: (T, B, N);
    on_floor: (T, B, M); opos: (T, B, M, 2); kind: (M,) object types.
    """

    model: Model
    seeds: tuple[int, ...]
    records: list
    steps: np.ndarray
    pos: np.ndarray
    phase: np.ndarray
    carrying: np.ndarray
    carried: np.ndarray
    assigned: np.ndarray
    on_floor: np.ndarray
    opos: np.ndarray
    kind: np.ndarray


def observe(model: Model, seeds) -> Rollout:
    """Run ``trial.run`` on ``seeds`` and keep a copy of the state after every step."""
    snaps: dict[str, list] = {k: [] for k in ("steps", "pos", "phase", "carrying", "carried", "assigned", "on_floor", "opos")}
    kinds = []

    def observer(step, swarm, objects):
        # Copies: the loop updates some arrays (objects.on_floor, objects.pos) in place.
        snaps["steps"].append(step)
        snaps["pos"].append(swarm.pos.copy())
        snaps["phase"].append(swarm.phase.copy())
        snaps["carrying"].append(swarm.carrying.copy())
        snaps["carried"].append(swarm.carried.copy())
        snaps["assigned"].append(swarm.assigned.copy())
        snaps["on_floor"].append(objects.on_floor.copy())
        snaps["opos"].append(objects.pos.copy())
        if not kinds:
            kinds.append(objects.kind.copy())

    records = trial.run(model, list(seeds), observer=observer)
    arrays = {k: np.asarray(v) for k, v in snaps.items()}
    return Rollout(model=model, seeds=tuple(seeds), records=records, kind=kinds[0], **arrays)


# Named rollouts shared by test_arena.py and test_trial.py: the paper's two experiment sets as
# configured, the trip update mode, the circular arena and a crowded arena with many contacts.
ROLLOUTS = {
    "set1": (("+experiment=set1",), (0, 1)),
    "set2": (("+experiment=set2",), (0, 1)),
    "set2-trip": (("+experiment=set2", "algorithm.pickup.update=trip"), (0, 1)),
    "set2-circle": (("+experiment=set2", "arena=circle", "timing.duration=60"), (0, 1)),
    "crowded": (("+experiment=set2", "arena.side=1.6", "swarm.robots=30", "swarm.objects=[12,12]",
                 "swarm.capability=[0.8,1.0]", "algorithm.leave.p_initial=0.08",
                 "timing.duration=60", "timing.search_time=10"), (0, 1)),
    # supply=rate (docs/model.md sec. 1): appearances, a floor below the cap, objects leaving.
    "set2-rate": (("+experiment=set2", "supply=rate", "supply.rate=[0.1,0.4]", "supply.initial=[3,10]",
                   "timing.duration=120"), (0, 1)),
}


@functools.lru_cache(maxsize=None)
def _rollout(name: str) -> Rollout:
    overrides, seeds = ROLLOUTS[name]
    return observe(Model.from_config(compose_config(*overrides)), seeds)


@pytest.fixture(scope="session")
def rollout():
    """``rollout(name) -> Rollout`` for a name in ROLLOUTS, simulated once per session."""
    return _rollout


# ---------------------------------------------------------------------------------------------
# A small store written once through runs.execute (the code path the CLI uses).

# experiment name -> (overrides, seeds). Real paper configs: long enough for the rules to reach
# their bounds, so the replay exercises the clamping. The experiment name is set on the config
# object: on the command line ``experiment=...`` selects a file of the experiment/ group.
NARROW = ("+experiment=set2", "timing.duration=120", "algorithm.leave.p_min=0.037", "algorithm.leave.p_max=0.043",
          "algorithm.pickup.p_min=0.07", "algorithm.pickup.p_max=0.08")
STORE_RUNS = {
    "set1": (("+experiment=set1",), (0, 1)),
    "set2": (("+experiment=set2",), (0, 1)),
    "set2-trip": (("+experiment=set2", "algorithm.pickup.update=trip"), (0, 1)),
    # In the paper's 180 s / 300 s runs P1 and P_obj-k (almost) never reach their bounds: narrow
    # bounds make the clamping happen, in both update modes.
    "narrow": (NARROW, (0, 1)),
    "narrow-trip": (NARROW + ("algorithm.pickup.update=trip",), (0, 1)),
    # The baselines' rules (docs/model.md sec. 3.4), replayed like the VDR.
    "set1-constant": (("+experiment=set1", "algorithm.leave.rule=constant"), (0, 1)),
    "set1-fixed": (("+experiment=set1", "algorithm.leave.rule=fixed"), (0, 1)),
    "set2-constant": (NARROW + ("algorithm.leave.rule=constant", "algorithm.pickup.rule=constant",
                                "algorithm.leave.delta=0.002", "algorithm.pickup.delta=0.004"), (0, 1)),
    "set2-uniform": (("+experiment=set2", "algorithm.assign=uniform", "algorithm.pickup.rule=fixed",
                      "algorithm.pickup.update=trip"), (0, 1)),
    # The rate supply (docs/model.md sec. 1) in both experiment sets.
    "set1-rate": (("+experiment=set1", "supply=rate", "supply.rate=0.1", "supply.initial=0"), (0, 1)),
    "set2-rate": (("+experiment=set2", "supply=rate", "supply.rate=[0.2,0.05]", "algorithm.pickup.update=trip"), (0, 1)),
}


def store_configs(root, names=tuple(STORE_RUNS), seeds=None) -> list[ForageConfig]:
    """The configs of STORE_RUNS (for ``names``, and ``seeds`` if given) writing into ``root``."""
    cfgs = []
    for name in names:
        overrides, all_seeds = STORE_RUNS[name]
        for s in all_seeds if seeds is None else seeds:
            cfg = compose_config(*overrides, f"seed={s}", f"store.root={root}")
            cfg.experiment = name
            validate(cfg)
            cfgs.append(cfg)
    return cfgs


@dataclass
class Store:
    """The shared store: ``root``, and the experiments whose writing failed (name -> error)."""

    root: Path
    errors: dict

    def require(self, *names: str) -> None:
        """Fail the calling test if any of these experiments could not be written."""
        for name in names:
            if name in self.errors:
                pytest.fail(f"writing experiment {name} to the store failed: {self.errors[name]}")


def write_shared_store(root: Path) -> Store:
    """Write the runs of STORE_RUNS into ``root``, each experiment separately, so a failure in one
    fails only the tests that need it."""
    errors = {}
    for name in STORE_RUNS:
        try:
            outcomes = runs.execute(store_configs(root, (name,)))
            assert all(o.status == "done" for o in outcomes), outcomes
        except Exception as e:  # reported by Store.require in the tests that read it
            errors[name] = f"{type(e).__name__}: {e}"
    return Store(root, errors)


@pytest.fixture(scope="session")
def shared_store(tmp_path_factory) -> Store:
    """A store holding the runs of STORE_RUNS, written once (treat as read-only).

    Under ``make test``'s worker processes it is written once for the whole run, by the first
    worker that needs it, into the folder the workers' temporary folders share; a worker that
    needs it meanwhile waits on a lock and then reads it (with the errors of the writing one).
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return write_shared_store(tmp_path_factory.mktemp("store"))
    import fcntl
    import json

    common = tmp_path_factory.getbasetemp().parent / "shared-store"
    common.mkdir(exist_ok=True)
    with open(common / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # released when the file closes (or the worker dies)
        written = common / "errors.json"
        if written.exists():
            return Store(common / "store", json.loads(written.read_text()))
        if (common / "store").exists():   # left half written by a worker that died: written again
            import shutil
            shutil.rmtree(common / "store")
        got = write_shared_store(common / "store")
        written.write_text(json.dumps(got.errors))
        return got


# ---------------------------------------------------------------------------------------------
# The command line, as a user runs it: a subprocess in a scratch working directory.


def run_forage(*args: str, cwd, env=None, check: bool = True) -> subprocess.CompletedProcess:
    """``python -m forage *args`` in ``cwd``; fails the test with its output if it exits non-zero."""
    res = subprocess.run([sys.executable, "-m", "forage", *args], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=600)
    if check and res.returncode != 0:
        pytest.fail(f"python -m forage {' '.join(args)} exited {res.returncode}\n"
                    f"stdout:\n{res.stdout}\nstderr:\n{res.stderr}")
    return res


@pytest.fixture(scope="session")
def forage_cli():
    """``forage_cli(*args, cwd=..., env=None, check=True) -> CompletedProcess``."""
    return run_forage


def reject_in_process(*args: str, cwd, monkeypatch, capsys) -> tuple[int, str, str]:
    """``python -m forage *args`` for a command line forage rejects, run in this process
    (``forage.__main__.cli`` as the console script calls it): (exit status, stdout, stderr).

    Only for rejections. A sweep rejected by the launcher's pre-flight has had Hydra set up its
    logging (handlers on the captured streams): every logger is put back as it was. Fails the
    test if the command returns instead of exiting.
    """
    import logging

    import forage.__main__ as main

    loggers = [logging.getLogger()] + [lg for lg in logging.Logger.manager.loggerDict.values() if isinstance(lg, logging.Logger)]
    saved = [(lg, lg.handlers[:], lg.level, lg.propagate, lg.disabled) for lg in loggers]
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", ["forage", *args])
    monkeypatch.setattr(main, "_job_started", False)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)   # cli sets it while Hydra runs
    capsys.readouterr()
    try:
        with pytest.raises(SystemExit) as exit_:
            main.cli()
    finally:
        known = {id(lg) for lg in loggers}
        for lg in logging.Logger.manager.loggerDict.values():   # loggers made meanwhile: no handlers of their own
            if isinstance(lg, logging.Logger) and id(lg) not in known:
                lg.handlers[:] = []
        for lg, handlers, level, propagate, disabled in saved:
            lg.handlers[:], lg.level, lg.propagate, lg.disabled = handlers, level, propagate, disabled
    out, err = capsys.readouterr()
    return exit_.value.code, out, err


@pytest.fixture
def forage_rejects(monkeypatch, capsys):
    """``forage_rejects(*args, cwd=...) -> (exit status, stdout, stderr)``: a rejected command
    line in this process (``reject_in_process``)."""
    return lambda *args, cwd: reject_in_process(*args, cwd=cwd, monkeypatch=monkeypatch, capsys=capsys)


# The CLI reference sweep of the launcher, worker and fault tests: 4 seeds of a small Set II,
# one batch in this process. Records do not depend on the launcher, the batching or the process
# (docs/launchers.md), so every way of running CLI_SWEEP must write exactly these values.
CLI_SMALL = ("+experiment=set2", "timing.duration=20", "timing.search_time=5", "swarm.robots=5", "swarm.objects=[4,4]")
CLI_SWEEP = ("-m", "seed=range(4)")


@pytest.fixture(scope="session")
def cli_reference(tmp_path_factory) -> Path:
    """The store of ``python -m forage CLI_SMALL CLI_SWEEP`` through forage's default launcher in
    this process (n_jobs=1), written once for the session (treat as read-only)."""
    tmp = tmp_path_factory.mktemp("cli-reference")
    run_forage(*CLI_SMALL, *CLI_SWEEP, f"store.root={tmp / 'store'}", "hydra.launcher.n_jobs=1", cwd=tmp)
    root = tmp / "store"
    assert sorted(store.read(root, "runs")["seed"]) == [0, 1, 2, 3]
    for t in store.TABLES:
        assert len(store.read(root, t)) > 0, f"reference table {t} is empty: a comparison would be vacuous"
    return root


def assert_quiet(res: subprocess.CompletedProcess, *scrub: os.PathLike) -> None:
    """No warning text in the output of a run (paths under test, which may contain any word, removed)."""
    text = res.stdout + res.stderr
    for p in scrub:
        text = text.replace(str(p), "<path>")
    assert "warn" not in text.lower(), f"warning text in the output:\n{text}"


@pytest.fixture(scope="session")
def quiet():
    """``quiet(result, *paths_to_scrub)``: assert that a run printed no warning."""
    return assert_quiet


# ---------------------------------------------------------------------------------------------
# The order of the test files. `make test` hands whole files to its worker processes (``--dist
# loadfile --no-loadscope-reorder``), in the order of the collection; the longest files go first,
# so no worker is left with a long file while the other one has run out of files (the longest
# first rule of scheduling). Measured with ``pytest --durations=0`` (docs/performance.md), the
# files taking 40 s or more of a worker's time under load, longest first; every other file after
# them, in its own order. The order of the tests inside a file is kept. Only the order changes:
# the same tests run, in one process (PYTEST_WORKERS=0) too.
LONGEST_FILES = ("test_compact.py", "test_tune.py", "test_regime.py", "test_faults.py", "test_bench_quick.py",
                 "test_pipelines.py", "test_job_configs.py", "test_cli.py", "test_pipelines_store.py",
                 "test_adaptation.py", "test_generalist.py", "test_integrity.py", "test_workers.py", "test_extending.py",
                 "test_launchers.py", "test_store.py", "test_install.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FILES)))   # stable: a file's order kept
