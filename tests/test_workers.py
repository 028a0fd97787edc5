"""Batches by shape, worker processes and submitit jobs (forage/runs.py, docs/launchers.md).

A sweep's runs are grouped by ``Model.shape_key()`` (cells that differ only in values such as
``robot.speed`` share a batch), cut into batches balanced over the workers, simulated in worker
processes or submitit jobs, and written one run per config. Whatever the batching and wherever a
batch runs, the store must hold the same values as runs made one by one in this process, and
the outcomes, the progress and the failures must be reported as in one process.
"""
from __future__ import annotations

import dataclasses
import io
import os
import signal
from concurrent import futures
from pathlib import Path

import pandas as pd
import pytest

from forage import progress, records, runs, store, trial
from forage.model import Model

from conftest import CLI_SMALL as SMALL, CLI_SWEEP
# Two parameter cells of one shape, and a cell of another shape (more robots).
CELLS = {"slow": ("robot.speed=0.05", "algorithm.leave.delta=0.0003"),
         "fast": ("robot.speed=0.2", "algorithm.leave.delta=0.001"),
         "wide": ("swarm.robots=7",)}
VOLATILE = {"created_at", "wall_s", "command", "git_revision", "git_dirty", "versions", "forage_version"} | set(store.STORAGE_COLUMNS)


@pytest.fixture(scope="module")
def configs(compose):
    """``configs(root, cells, seeds)``: one config per cell and seed, writing into ``root``."""
    def make(root, cells=("slow", "fast"), seeds=(0, 1, 2)):
        return [compose(*SMALL, *CELLS[c], f"seed={s}", f"store.root={root}") for c in cells for s in seeds]
    return make


def values(root: Path) -> dict[str, pd.DataFrame]:
    """Every table without the columns that differ between two writes, rows in a canonical order."""
    out = {}
    for t in store.TABLES:
        df = store.read(root, t)
        df = df.drop(columns=[c for c in df.columns if c in VOLATILE])
        out[t] = df.sort_values(list(df.columns), kind="stable").reset_index(drop=True)
    return out


def assert_same_store(a: Path, b: Path) -> None:
    va, vb = values(a), values(b)
    for t in store.TABLES:
        assert len(va[t]) > 0, f"table {t} is empty: the comparison would be vacuous"
        pd.testing.assert_frame_equal(va[t], vb[t], check_exact=True, obj=t)


@pytest.fixture(scope="module")
def one_by_one(configs, tmp_path_factory) -> Path:
    """Every config of the three cells run alone (a batch of one each), in this process."""
    root = tmp_path_factory.mktemp("one-by-one") / "store"
    for cfg in configs(root, ("slow", "fast", "wide")):
        assert [o.status for o in runs.execute([cfg])] == ["done"]
    return root


def counting_trial_runs(monkeypatch) -> list[list[int]]:
    """Record the seeds of every ``trial.run`` call made by forage.runs in this process."""
    calls = []
    real = trial.run

    def run(model, seeds, **k):
        calls.append(list(seeds))
        return real(model, seeds, **k)

    monkeypatch.setattr(runs.trial, "run", run)
    return calls


# -- planning ---------------------------------------------------------------------------------


def test_cells_of_one_shape_share_a_batch_and_other_shapes_do_not(configs, tmp_path):
    models = [Model.from_config(c) for c in configs(tmp_path, ("slow", "wide", "fast"), (0, 1))]
    assert runs.plan(models) == [[0, 1, 4, 5], [2, 3]]
    assert runs.plan(models, max_batch=3) == [[0, 1], [4, 5], [2, 3]]


@pytest.mark.parametrize("n_runs, n_jobs, max_batch", [(600, 2, 256), (600, 1, 256), (20, 2, 256), (600, 3, 100),
                                                       (7, 4, 256), (1, 2, 256)])
def test_batches_are_even_and_balanced_over_the_workers(compose, n_runs, n_jobs, max_batch):
    base = Model.from_config(compose(*SMALL))
    models = [dataclasses.replace(base, cfg=dataclasses.replace(base.cfg, seed=s)) for s in range(n_runs)]
    batches = runs.plan(models, n_jobs, max_batch)
    assert sorted(i for b in batches for i in b) == list(range(n_runs))
    assert max(map(len, batches)) <= max_batch
    sizes = [len(b) for b in batches]
    if n_jobs == 1:
        assert max(sizes) - min(sizes) <= 1 and len(batches) == -(-n_runs // max_batch)
    else:
        # Every worker gets work when there is enough, and none much more than its share.
        assert len(batches) >= min(n_jobs, n_runs)
        busiest = runs._busiest([runs._cost(base) * n for n in sizes], n_jobs)
        assert busiest <= runs._cost(base) * max(runs.BALANCE * n_runs / n_jobs, -(-n_runs // n_jobs))
    expected = {(600, 2): [200, 200, 100, 100], (7, 4): [2, 2, 2, 1], (20, 2): [10, 10], (1, 2): [1]}
    if (n_runs, n_jobs) in expected:
        assert sizes == expected[n_runs, n_jobs]


# -- one batch, several cells ---------------------------------------------------------------------


def test_a_mixed_sweep_is_one_batch_and_writes_what_runs_alone_write(configs, one_by_one, tmp_path, monkeypatch):
    calls = counting_trial_runs(monkeypatch)
    root = tmp_path / "store"
    cfgs = configs(root, ("fast", "wide", "slow"))
    outcomes = runs.execute(cfgs)
    assert [o.status for o in outcomes] == ["done"] * 9
    assert [o.seed for o in outcomes] == [0, 1, 2] * 3          # in the order of the configs
    assert sorted(map(len, calls)) == [3, 6]                    # slow+fast together, wide alone
    assert_same_store(root, one_by_one)


def test_a_trial_is_the_same_at_every_position_of_a_mixed_batch(configs, tmp_path):
    cfgs = configs(tmp_path, ("slow", "fast"), (4, 5))
    models = [Model.from_config(c) for c in cfgs]
    alone = [trial.run(m, [c.seed])[0] for m, c in zip(models, cfgs)]
    from conftest import assert_same_record

    for shift in range(len(cfgs)):
        order = list(range(shift, len(cfgs))) + list(range(shift))
        recs = trial.run([models[i] for i in order], [cfgs[i].seed for i in order])
        for pos, (i, rec) in enumerate(zip(order, recs)):
            assert_same_record(rec, alone[i], f"config {i} at position {pos} of {order}")


def test_a_failing_cell_of_a_mixed_batch_fails_alone(configs, tmp_path, monkeypatch, caplog):
    real = trial.run

    def run(model, seeds, **k):  # any batch holding a "fast" trial fails
        if any(m.cfg.robot.speed == 0.2 for m in (model if isinstance(model, list) else [model])):
            raise trial.SimulationError("planted failure")
        return real(model, seeds, **k)

    monkeypatch.setattr(runs.trial, "run", run)
    root = tmp_path / "store"
    outcomes = runs.execute(configs(root), keep_going=True)
    assert [o.status for o in outcomes] == ["done"] * 3 + ["failed"] * 3
    assert all(isinstance(o.error, trial.SimulationError) for o in outcomes[3:])
    assert "simulating each cell on its own" in caplog.text
    assert len(store.read(root, "runs")) == 3 and store.main(["verify", str(root)]) == 0
    with pytest.raises(trial.SimulationError, match="planted failure"):
        runs.execute(configs(tmp_path / "again"))


def test_tables_take_their_columns_from_the_store_schemas(configs, compose, tmp_path):
    cfg = configs(tmp_path, ("fast",), (0,))[0]
    model = Model.from_config(cfg)
    rec = trial.run(model, [0])[0]
    built = records.tables(cfg, model, rec, "abc", 0.1, runs.provenance.collect())
    assert set(built) == set(store.TABLES)
    for t in store.TABLES:   # the optional columns: algorithm=threshold only
        assert list(built[t]) == [c for c in store.SCHEMAS[t].names if c not in store.OPTIONAL.get(t, ())], t
    cfg = compose(*SMALL, "algorithm=threshold", "algorithm.pickup=null", f"store.root={tmp_path}")
    model = Model.from_config(cfg)
    built = records.tables(cfg, model, trial.run(model, [0])[0], "abc", 0.1, runs.provenance.collect())
    for t in store.TABLES:   # all but the columns of swarm.schedule (docs/model.md sec. 7)
        assert list(built[t]) == [c for c in store.SCHEMAS[t].names if c not in ("joined_s", "failed_s")], t


# -- worker processes -------------------------------------------------------------------------------


def test_workers_write_the_same_store_and_report_in_order(configs, one_by_one, tmp_path, monkeypatch):
    calls = counting_trial_runs(monkeypatch)  # counts calls in this process only
    root = tmp_path / "store"
    cfgs = configs(root, ("slow", "wide", "fast"))
    term = Terminal()
    with progress.sweep(total=len(cfgs), stream=term) as bar:
        outcomes = runs.execute(cfgs, n_jobs=2, min_parallel_s=0, bar=bar)
    assert calls == [], "the batches ran in this process, not in workers"
    assert [o.status for o in outcomes] == ["done"] * 9 and [o.seed for o in outcomes] == [0, 1, 2] * 3
    assert bar.done == 9
    assert_same_store(root, one_by_one)
    text = term.getvalue()
    assert "9/9" in text and "2 workers" in text and "trial-step" in text
    # A rerun skips everything, in this process.
    again = runs.execute(cfgs, n_jobs=2, min_parallel_s=0)
    assert [o.status for o in again] == ["skipped"] * 9 and calls == []


def test_a_small_sweep_stays_in_this_process(configs, tmp_path, monkeypatch):
    calls = counting_trial_runs(monkeypatch)
    runs.execute(configs(tmp_path / "store"), n_jobs=2)
    assert sorted(map(len, calls)) == [6]


def test_a_write_fault_in_a_worker_is_the_runs_error(configs, tmp_path):
    root = tmp_path / "store"
    root.mkdir()
    (root / "events").write_text("not a directory")  # the events files cannot be written
    cfgs = configs(root)
    outcomes = runs.execute(cfgs, n_jobs=2, min_parallel_s=0, keep_going=True)
    assert [o.status for o in outcomes] == ["failed"] * 6
    assert all(isinstance(o.error, store.StoreError) and "events" in str(o.error) for o in outcomes)
    with pytest.raises(store.StoreError, match="Not a directory"):
        runs.execute(cfgs, n_jobs=2, min_parallel_s=0)
    assert not list(root.glob("*/*/*.parquet")) and store.temporaries(root) == []


def test_a_dead_worker_fails_its_runs_with_a_worker_error(configs, tmp_path, monkeypatch):
    pools = []

    class Pool(futures.ProcessPoolExecutor):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            pools.append(self)

    real_wait = futures.wait

    def wait(fs, **k):  # kill every worker the first time the parent waits
        if pools and not getattr(pools[0], "killed", False):
            for p in pools[0]._processes.values():
                os.kill(p.pid, signal.SIGKILL)
            pools[0].killed = True
        return real_wait(fs, **k)

    monkeypatch.setattr(runs.futures, "ProcessPoolExecutor", Pool)
    monkeypatch.setattr(runs.futures, "wait", wait)
    outcomes = runs.execute(configs(tmp_path / "store"), n_jobs=2, min_parallel_s=0, keep_going=True)
    assert pools and all(o.status == "failed" and isinstance(o.error, runs.WorkerError) for o in outcomes)
    assert isinstance(outcomes[0].error, OSError)  # the command line reports it in one line


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


# -- the command line: workers, submitit ----------------------------------------------------------

SWEEP = (*SMALL, *CLI_SWEEP)   # the reference store of this sweep: conftest.cli_reference


@pytest.mark.slow
def test_the_cli_on_two_workers_writes_the_same_store_and_summary(forage_cli, cli_reference, tmp_path):
    root = tmp_path / "store"
    args = (*SWEEP, f"store.root={root}", "hydra.launcher.n_jobs=2", "hydra.launcher.min_parallel_s=0")
    res = forage_cli(*args, cwd=tmp_path)
    log = res.stdout + res.stderr
    assert "forage: 4 runs done, 0 skipped (already complete), 0 failed" in log
    assert log.count(") written to") == 4
    assert_same_store(root, cli_reference)
    again = forage_cli(*args, cwd=tmp_path)
    assert "forage: 0 runs done, 4 skipped (already complete), 0 failed" in again.stdout + again.stderr


@pytest.mark.slow
def test_a_write_fault_in_a_worker_fails_the_cli_in_one_line(forage_cli, tmp_path):
    root = tmp_path / "store"
    root.mkdir()
    (root / "trajectories").write_text("not a directory")
    res = forage_cli(*SWEEP, f"store.root={root}", "hydra.launcher.n_jobs=2", "hydra.launcher.min_parallel_s=0",
                     cwd=tmp_path, check=False)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    assert "Traceback" not in out
    assert out.strip().splitlines()[-1].startswith("forage: run failed: StoreError: cannot write")
    assert "forage: 0 runs done, 0 skipped (already complete), 4 failed" in out


@pytest.mark.slow
def test_submitit_runs_one_job_per_batch_and_writes_the_same_store(forage_cli, cli_reference, tmp_path):
    pytest.importorskip("submitit")
    root = tmp_path / "store"
    res = forage_cli(*SWEEP, f"store.root={root}", "hydra.launcher.executor=submitit",
                     "hydra.launcher.submitit.cluster=local", "hydra.launcher.max_batch=2",
                     f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    log = res.stdout + res.stderr
    assert "2 batches submitted as local jobs" in log, log
    assert "forage: 4 runs done, 0 skipped (already complete), 0 failed" in log
    results = list((tmp_path / "sweep" / ".submitit").glob("*/*_result.pkl"))  # one per job
    assert len(results) == 2, results
    assert_same_store(root, cli_reference)


def test_an_unknown_executor_is_rejected_before_any_job_runs(forage_rejects, tmp_path):
    code, _, err = forage_rejects(*SWEEP, f"store.root={tmp_path / 'store'}", "hydra.launcher.executor=ray", cwd=tmp_path)
    assert code == 2
    assert "hydra.launcher.executor='ray': must be one of processes, submitit" in err
    assert not (tmp_path / "store").exists()


def test_n_jobs_defaults_to_every_core():
    from forage.launcher import BatchLauncher, cores

    assert BatchLauncher().n_jobs == cores() >= 1
    assert BatchLauncher(n_jobs=1).n_jobs == 1


# -- composing a big sweep ------------------------------------------------------------------------


def grammar_seed(overrides):
    """The position and value of a job's single plain ``seed=<int>``, read with Hydra's grammar."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    found = None
    for i, o in enumerate(OverridesParser.create().parse_overrides(list(overrides))):
        if o.key_or_group == "seed":
            v = o.value()
            if found is not None or o.type.name != "CHANGE" or o.package is not None or type(v) is not int:
                return None
            found = (i, v)
    return found


@pytest.mark.parametrize("overrides", [
    ["seed=7", "robot.speed=0.2"], ["seed=0"], ["seed=-3"], ["seed=+5"], ["seed=007"], ["seed=1_000"],
    ["seed=5 "], ["seed=3.0"], ["seed=true"], ["++seed=4"], ["+seed=4"], ["seed@foo=3"], ["seed=5", "~seed"],
    ["seeds=3", "seed=2"], ["seed=1", "seed=2"], ["robot.speed=0.1"], ["seed='5'"]])
def test_the_seed_of_a_job_is_read_as_hydra_reads_it(overrides):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from forage import launcher

    assert launcher._seed_override(OverridesParser.create(), overrides) == grammar_seed(overrides)
