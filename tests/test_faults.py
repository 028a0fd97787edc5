"""Fault injection (issue 6): kills, failed writes, unwritable stores, concurrent sweeps.

Faults are real where a test can make them real: a sweep is SIGKILLed (by itself, after a chosen
number of runs or in the middle of writing a file, so the outcome does not depend on timing),
two sweeps write into one store at the same time. A full or read-only disk is simulated: the
tests run as root, and root may write into a chmod-read-only directory, so "read-only" is a store
root whose parent is a regular file (a real NotADirectoryError) or an ``os.replace`` that raises
EROFS, and "full" is a Parquet write that writes part of the file and raises ENOSPC.

Every scenario ends with the same checks: every visible file readable, ``verify`` clean after
the rerun, and values identical to an uninterrupted sweep (apart from times and provenance).
"""
from __future__ import annotations

import errno
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from forage import phases, rules, runs, store, trial
from forage.arena import Arena
from forage.config import config_hash

from conftest import CLI_SMALL as SMALL, CLI_SWEEP as SWEEP
# Two batches of two runs, in this process: a kill can fall before, inside or after either batch.
BATCHED = ("hydra.launcher.max_batch=2", "hydra.launcher.n_jobs=1")
# Columns that legitimately differ between two writes of the same run.
VOLATILE = {"created_at", "wall_s", "command", "git_revision", "git_dirty", "versions", "forage_version"} | set(store.STORAGE_COLUMNS)
SORT = {"runs": ["run_id"], "robots": ["run_id", "robot"], "events": ["run_id", "seq"],
        "trajectories": ["run_id", "step", "robot"], "objects": ["run_id", "step", "object", "kind"], "nest": ["run_id", "step"]}

# A child process that runs the CLI with a fault planted in the store (no test hook in forage):
#   kill-after-batches N  SIGKILL itself right after the N-th batch is written;
#   kill-in-write N       SIGKILL itself half-way through writing the N-th Parquet file;
#   fail-delta D,...    trial.run raises for models with algorithm.leave.delta in D.
CHILD = r"""
import io, os, signal, sys
import forage.store as store
import forage.trial as trial
mode, arg = os.environ["FAULT"].split(" ", 1)
if mode == "kill-after-batches":
    real, count = store.write_batch, [0]
    def write_batch(*a, **k):
        out = real(*a, **k)
        count[0] += 1
        if count[0] == int(arg):
            os.kill(os.getpid(), signal.SIGKILL)
        return out
    store.write_batch = write_batch
elif mode == "kill-in-write":
    real, count = store.writing.pq.write_table, [0]
    def write_table(table, where, **k):
        count[0] += 1
        if count[0] < int(arg):
            return real(table, where, **k)
        buf = io.BytesIO()
        real(table, buf, **k)
        data = buf.getvalue()
        where.write(data[: len(data) // 2])
        if not isinstance(where, io.BytesIO):  # a runs file is sealed in memory first
            where.flush()
            os.fsync(where.fileno())
        os.kill(os.getpid(), signal.SIGKILL)
    store.writing.pq.write_table = write_table
elif mode == "fail-delta":
    real, bad = trial.run, {float(d) for d in arg.split(",")}
    def run(model, seeds, **k):
        for m in (model if isinstance(model, (list, tuple)) else [model]):   # a mixed batch: a list
            if m.cfg.algorithm.leave.delta in bad:
                raise trial.SimulationError(f"planted failure for delta={m.cfg.algorithm.leave.delta}")
        return real(model, seeds, **k)
    trial.run = run
sys.argv = ["forage", *sys.argv[1:]]
from forage.__main__ import cli
cli()
"""


def _child(fault: str, *args: str, cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, FAULT=fault)
    return subprocess.run([sys.executable, "-c", CHILD, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=600)


def tables_of(root) -> dict[str, pd.DataFrame]:
    """Every table of the store without the volatile columns, in a canonical row order."""
    out = {}
    for t in store.TABLES:
        df = store.read(root, t)
        df = df.drop(columns=[c for c in df.columns if c in VOLATILE])
        out[t] = df.sort_values(SORT[t], ignore_index=True)
    return out


def assert_same_values(a: dict, b: dict, run_ids=None) -> None:
    for t in store.TABLES:
        x, y = a[t], b[t]
        if run_ids is not None:
            x = x[x.run_id.isin(run_ids)].reset_index(drop=True)
            y = y[y.run_id.isin(run_ids)].reset_index(drop=True)
        assert len(x) > 0
        pd.testing.assert_frame_equal(x, y, check_exact=True, obj=t)


def assert_sound(root, n_runs: int) -> None:
    """Every file readable, one file per table per batch, n_runs runs, no temporaries, verify clean."""
    batches = sorted(f.name for f in (Path(root) / "runs").glob("experiment=*/*.parquet"))
    for t in store.TABLES:
        files = list((Path(root) / t).glob("experiment=*/*.parquet"))
        assert sorted(f.name for f in files) == batches, (t, files)
        for f in files:
            pq.read_table(f)
    assert len(store.read(root, "runs")) == n_runs
    assert store.temporaries(root) == [] and store.orphans(root) == []
    assert store.main(["verify", str(root)]) == 0


def rerun_in_process(root, compose, caplog) -> str:
    """The rerun of ``SMALL SWEEP BATCHED`` into ``root`` as the CLI makes it (``runs.execute`` of
    the same configs, batches of 2, in this process; the CLI's own rerun is
    test_sigkill_midway_then_rerun's): the log it wrote."""
    cfgs = [compose(*SMALL, f"seed={s}", f"store.root={root}") for s in range(4)]
    caplog.clear()
    with caplog.at_level("INFO", logger="forage.runs"):
        outcomes = runs.execute(cfgs, max_batch=2)
    assert all(o.status in ("done", "skipped") for o in outcomes), outcomes
    return caplog.text


def visible_files_readable(root) -> None:
    for f in Path(root).glob("*/experiment=*/*.parquet"):
        pq.read_table(f)  # raises on a torn file


@pytest.fixture(scope="module")
def reference(cli_reference):
    """The uninterrupted CLI sweep over seeds 0..3 (conftest.cli_reference): (root, tables)."""
    assert_sound(cli_reference, 4)
    return cli_reference, tables_of(cli_reference)


def test_sigkill_midway_then_rerun(tmp_path, forage_cli, reference):
    root = tmp_path / "store"
    res = _child("kill-after-batches 1", *SMALL, *SWEEP, *BATCHED, f"store.root={root}", cwd=tmp_path)
    assert res.returncode == -9, res.stdout + res.stderr
    visible_files_readable(root)
    assert len(store.read(root, "runs")) == 2
    rerun = forage_cli(*SMALL, *SWEEP, *BATCHED, f"store.root={root}", cwd=tmp_path)
    log = rerun.stdout + rerun.stderr
    assert log.count(") already complete in") == 2 and log.count(") written to") == 2
    assert_sound(root, 4)
    assert_same_values(tables_of(root), reference[1])


# Parquet writes of a sweep of two batches: per batch robots, events, trajectories, objects, nest,
# then runs (sealed in memory first, so a kill there leaves no temporary file). A kill in write k
# tears that file; the batches before it are complete, the data files of its own batch written
# before it are leftovers named by no runs row. Every point of the two batches; 2, 6 and 8 (inside a
# batch, in its manifest, inside the second batch) also run in a reduced suite (-m 'not slow').
WRITES = [*store.HASHED, None]
assert WRITES == ["robots", "events", "trajectories", "objects", "nest", None]


@pytest.mark.parametrize("write", [pytest.param(k, marks=() if k in (2, 6, 8) else pytest.mark.slow)
                                   for k in range(1, 2 * len(WRITES) + 1)])
def test_sigkill_during_a_file_write_then_rerun(tmp_path, compose, caplog, reference, write):
    n = len(WRITES)
    complete, torn, before = (0 if write <= n else 2), WRITES[(write - 1) % n], (write - 1) % n
    root = tmp_path / "store"
    res = _child(f"kill-in-write {write}", *SMALL, *SWEEP, *BATCHED, f"store.root={root}", cwd=tmp_path)
    assert res.returncode == -9, res.stdout + res.stderr
    visible_files_readable(root)  # a torn file is only a temporary
    temps = store.temporaries(root)
    assert [(t.name[0], t.parent.parent.name) for t in temps] == ([(".", torn)] if torn else [])
    assert len(store.leftovers(root)) == before  # the unfinished batch's data files, named by no runs row
    assert len(store.read(root, "runs")) == complete  # the unfinished batch shows no run
    rep = store.verify(root)
    assert len(rep["complete"]) == complete and len(rep["incomplete"]) == (2 if before else 0)
    assert all("no runs file (never finished)" in e for e in rep["incomplete"])
    assert sorted(rep["orphaned"]) == sorted(map(str, temps + store.leftovers(root)))
    assert len(store.read(root, "events").run_id.unique()) == complete
    log = rerun_in_process(root, compose, caplog)
    assert ("of a batch that never finished" in log) == bool(before)
    assert ("removed orphaned temporary file" in log) == bool(torn)
    assert log.count(") already complete in") == complete and log.count(") written to") == 4 - complete
    assert_sound(root, 4)
    assert_same_values(tables_of(root), reference[1])


def test_a_file_size_limit_leaves_nothing_visible(tmp_path, forage_cli, reference):
    """A real write fault: the sweep runs under a file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored, so
    the write fails with EFBIG) that the batch's runs file (its manifest, written last) exceeds and
    its data files do not: they are written, then the manifest fails. The sweep fails in one line,
    and no run, temporary or leftover file is visible; the rerun without the limit writes the same
    values as a clean sweep."""
    sizes = {t: max(f.stat().st_size for f in (reference[0] / t).glob("experiment=*/*.parquet")) for t in store.TABLES}
    limit = max(v for t, v in sizes.items() if t != "runs") + 1
    assert sizes["runs"] > limit, sizes

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    root = tmp_path / "store"
    res = subprocess.run([sys.executable, "-m", "forage", *SMALL, *SWEEP, f"store.root={root}"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600, preexec_fn=limited)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "File too large" in res.stderr and "Traceback" not in res.stderr
    visible_files_readable(root)
    assert store.read(root, "runs").empty and store.temporaries(root) == [] and store.leftovers(root) == []
    assert not list(root.glob("*/experiment=*/*.parquet"))
    assert store.main(["verify", str(root)]) == 0
    forage_cli(*SMALL, *SWEEP, f"store.root={root}", cwd=tmp_path)
    assert_sound(root, 4)
    assert_same_values(tables_of(root), reference[1])


def test_two_sweeps_into_one_store_at_once(tmp_path, reference):
    root = tmp_path / "store"
    cmd = [sys.executable, "-m", "forage", *SMALL, f"store.root={root}"]
    procs = [subprocess.Popen(cmd + list(sweep), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for sweep in (SWEEP, ("-m", "seed=3,2,1,0"))]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert_sound(root, 4)
    assert_same_values(tables_of(root), reference[1])


def test_same_values_alone_as_in_the_sweep(tmp_path, forage_cli, reference, compose):
    """A single run writes the values of its seed in the sweep (the sweep under Hydra's basic
    launcher: test_launchers.py, the one basic-launcher check)."""
    alone = tmp_path / "alone"
    forage_cli(*SMALL, "seed=2", f"store.root={alone}", cwd=tmp_path)
    rid = config_hash(compose(*SMALL, "seed=2"))
    assert_same_values(tables_of(alone), reference[1], [rid])
    assert_sound(alone, 1)


def test_sweep_reports_every_failed_job(tmp_path):
    root = tmp_path / "store"
    # One process: the planted failure patches this process's trial.run, which a worker would not
    # see (whether a sweep uses workers depends on measured costs, so on the machine's load).
    res = _child("fail-delta 0.0009,0.0012", *SMALL, "-m", "algorithm.leave.delta=0.0006,0.0009,0.0012", "seed=0,1",
                 "hydra.launcher.n_jobs=1", f"store.root={root}", cwd=tmp_path)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    for delta in ("0.0009", "0.0012"):
        for seed in (0, 1):
            failed = [ln for ln in out.splitlines() if "failed" in ln and f"algorithm.leave.delta={delta}" in ln
                      and f"seed={seed}" in ln and "planted failure" in ln]
            assert failed, f"no report of job delta={delta} seed={seed}:\n{out}"
    assert "Traceback" not in out
    assert out.strip().splitlines()[-1].startswith("forage: run failed")
    assert len(store.read(root, "runs")) == 2  # the good batch was written
    assert store.main(["verify", str(root)]) == 0


def test_unwritable_store_root_fails_with_one_line(tmp_path, forage_cli):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    res = forage_cli(*SMALL, f"store.root={blocker / 'store'}", cwd=tmp_path, check=False)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 1
    assert len(lines) == 1 and lines[0].startswith("forage: run failed") and str(blocker / "store") in lines[0]
    assert "Not a directory" in lines[0] and "Traceback" not in res.stderr
    assert blocker.read_text() == "not a directory"


# ---------------------------------------------------------------------------------------------
# In-process faults: a full disk, a read-only file system, a non-finite state.


@pytest.fixture(scope="module")
def cfgs(compose):
    return lambda root, seeds=(0, 1, 2): [compose(*SMALL, f"seed={s}", f"store.root={root}") for s in seeds]


@pytest.fixture(scope="module")
def in_process_reference(tmp_path_factory, cfgs):
    root = tmp_path_factory.mktemp("inproc") / "store"
    runs.execute(cfgs(root))
    return tables_of(root)


def test_full_disk_leaves_nothing_half_written(tmp_path, monkeypatch, cfgs, in_process_reference):
    root = tmp_path / "store"
    real, count = store.writing.pq.write_table, [0]

    def write_table(table, where, **k):
        count[0] += 1
        if count[0] == 3:  # the batch's trajectories: half a file, then the disk is full
            where.write(b"PAR1" + b"\0" * 100)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(table, where, **k)

    monkeypatch.setattr(store.writing.pq, "write_table", write_table)
    configs = cfgs(root)
    with pytest.raises(store.StoreError, match="No space left on device") as err:
        runs.execute(configs)
    assert "trajectories/experiment=set2/b" in str(err.value)
    assert store.temporaries(root) == [] and store.leftovers(root) == []
    assert not list(root.glob("*/*/*.parquet"))  # the files of the batch written before the fault are gone
    assert [store.run_status(root, "set2", config_hash(c)) for c in configs] == ["missing"] * 3
    assert store.main(["verify", str(root)]) == 0
    monkeypatch.setattr(store.writing.pq, "write_table", real)
    outcomes = runs.execute(configs)
    assert [o.status for o in outcomes] == ["done", "done", "done"]
    assert_sound(root, 3)
    assert_same_values(tables_of(root), in_process_reference)


def test_read_only_file_system_is_a_clear_error(tmp_path, monkeypatch, cfgs):
    root = tmp_path / "store"

    def replace(src, dst):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dst))

    monkeypatch.setattr(store.writing.os, "replace", replace)
    with pytest.raises(store.StoreError, match="Read-only file system"):
        runs.execute(cfgs(root, (0,)))
    assert store.temporaries(root) == []
    assert not list(root.glob("*/*/*.parquet"))


def test_store_root_check_happens_before_simulating(tmp_path, monkeypatch, cfgs):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setattr(runs.trial, "run", lambda *a, **k: pytest.fail("simulated before checking the store"))
    with pytest.raises(store.StoreError, match="not writable"):
        runs.execute(cfgs(blocker / "store", (0,)))


def _poison_p1(monkeypatch):
    real = rules.vdr

    def vdr(p, *a, **k):  # every learning update yields NaN
        p, ns, nf = real(p, *a, **k)
        return np.full_like(p, np.nan), ns, nf

    monkeypatch.setitem(rules.RULES, "vdr", vdr)


def _poison_position(monkeypatch):
    """The third clamp of the positions returns a NaN (a NaN, since an inf would be clipped
    back to the wall by the next clamp). trial.py clamps with Arena.clamp, clamp_xy or clamp_rows."""
    calls = [0]

    def poisoned(real, xy: bool):
        def clamp(self, *args):
            out = real(self, *args)
            calls[0] += 1
            if calls[0] == 3:
                if xy:
                    out = (out[0].copy(), out[1])
                    out[0][0] = np.nan
                else:
                    out = out.copy()
                    out[0, 0] = np.nan
            return out
        return clamp

    for name, xy in (("clamp", False), ("clamp_xy", True), ("clamp_rows", False)):
        if hasattr(Arena, name):
            monkeypatch.setattr(Arena, name, poisoned(getattr(Arena, name), xy))


def _poison_pobj(monkeypatch):
    """From step 3 on, P_obj-2 of robot 0 is NaN (P1 and the positions stay finite)."""
    real = phases.step

    def step(par, st, world, t, u):
        real(par, st, world, t, u)
        if t >= 3:
            st.pobj[0, 1] = np.nan

    monkeypatch.setattr(phases, "step", step)


@pytest.mark.parametrize("quantity,poison", [("P1", _poison_p1), ("position", _poison_position),
                                             ("P_obj", _poison_pobj)])
def test_non_finite_state_stops_the_run_naming_quantity_and_step(tmp_path, monkeypatch, cfgs, quantity, poison):
    root = tmp_path / "store"
    poison(monkeypatch)
    with pytest.raises(trial.SimulationError, match=rf"non-finite {'robot ' if quantity == 'position' else ''}"
                                                    rf"{quantity} at step \d+ \(trial seed [01], robot \d+\)"):
        runs.execute(cfgs(root, (0, 1)))
    assert not list(root.glob("*/*/*.parquet"))
