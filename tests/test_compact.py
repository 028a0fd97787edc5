"""Compacting the store (``python -m forage.store compact``) end to end.

Every store here is written through ``store.write_batch`` (what ``runs.execute`` calls) from runs
simulated once per module: many small batches, the per-run layout of schema versions 1 and 2,
reruns that leave two copies of a run, and a mix of all three. The claims checked:

* a reader gets the same values before and after compact (every table, exactly, storage columns
  aside), with one copy of each run left, ceil(runs / runs_per_file) batches per experiment and set
  of tables held (runs of the per-run layout hold no nest table: their batches have none), no
  leftover or temporary file, a clean ``verify``, and a second compact a no-op;
* a compact killed at any of its file operations (a fork of a helper process that exits at the
  k-th ``os.replace`` / ``os.unlink``: every 7th k, and every k in a slow test) or SIGKILLed at a
  random time (slow) leaves a store that reads the same values, with no copy damaged, and that a
  second compact (taking over the dead compact's lock) brings to the same clean state;
* a batch another writer adds while compact runs, finished or half written, survives untouched,
  and so does compact's own new batch from a cleaner in its process;
* a live lock stops compact (StoreError naming the lock file; the command line exits 1), a dead
  one (or one left empty long ago) is taken over; ``--runs-per-file 0`` exits 2.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from forage import runs, store
from forage.config import config_hash, validate
from forage.store import maintenance, writing

TINY = ("+experiment=set2", "timing.duration=5", "timing.search_time=2", "swarm.robots=3", "swarm.objects=[3,3]")
SORT = {"runs": ["run_id"], "robots": ["run_id", "robot"], "events": ["run_id", "seq"],
        "trajectories": ["run_id", "step", "robot"], "objects": ["run_id", "step", "object", "kind"], "nest": ["run_id", "step"]}
STORAGE = list(store.STORAGE_COLUMNS)
LOCK = ".compact.lock"
# Batch names that sort before and after every batch written now (readers take the first
# complete copy in that order); their writer's pid is above any pid_max (a writer long gone).
EARLY = f"b19700101T000000-{store.HOST}-4194305-00000000"
LATE = f"b99991231T235959-{store.HOST}-4194305-ffffffff"


# ---------------------------------------------------------------------------------------------
# Runs, simulated once; stores built from them.


def simulate(compose, tmp: Path, runs_of: list[tuple[str, int]]) -> dict:
    """(experiment, seed) -> the store.Run that runs.execute writes for that TINY config (captured
    at store.write_batch, so the same runs can be written as batches of any size and name)."""
    got: list = []
    cfgs = []
    for exp, seed in runs_of:
        cfg = compose(*TINY, f"seed={seed}", f"store.root={tmp}")
        cfg.experiment = exp
        validate(cfg)
        cfgs.append(cfg)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(store, "write_batch", lambda root, rs, name=None: got.extend(rs) or "captured")
        assert [o.status for o in runs.execute(cfgs)] == ["done"] * len(cfgs)
    by_id = {(r.experiment, r.run_id): r for r in got}
    return {(cfg.experiment, cfg.seed): by_id[cfg.experiment, config_hash(cfg)] for cfg in cfgs}


@pytest.fixture(scope="module")
def sims(tmp_path_factory, compose):
    """``first``: runs of set2 (seeds 0-6) and other (seeds 0-1); ``again``: set2 seeds 0-3
    simulated a second time (a rerun: same run ids and rows, another created_at and wall_s)."""
    tmp = tmp_path_factory.mktemp("sims")
    first = simulate(compose, tmp / "a", [("set2", s) for s in range(7)] + [("other", s) for s in range(2)])
    again = simulate(compose, tmp / "b", [("set2", s) for s in range(4)])
    for s in range(4):
        assert again["set2", s].run_id == first["set2", s].run_id
    # The rerun differs from the first copy, so the copy compact keeps is observable.
    assert any(again["set2", s].tables["runs"]["wall_s"][0] != first["set2", s].tables["runs"]["wall_s"][0]
               for s in range(4))
    return first, again


def write(root: Path, batches: list, names=None) -> list[str]:
    """Write each list of Runs as one batch; returns the batch names."""
    names = names or [None] * len(batches)
    return [store.write_batch(root, rs, name=n) for rs, n in zip(batches, names)]


def to_per_run(root: Path, experiment: str, batch: str, version: int) -> str:
    """Rewrite a batch of one run as forage wrote it before batches: its files named by its run
    id, metadata naming the run (config, config_hash, run_id, experiment, table), the runs row
    without file_* columns, no nest table (nor its runs columns). Version 2: page checksums, the
    sha256_* columns and the runs file's own SHA-256; version 1 (as tests/test_integrity.py
    as_legacy): none of these."""
    row = pq.read_table(store.batch_path(root, "runs", experiment, batch)).to_pylist()
    assert len(row) == 1
    rid, config = row[0]["run_id"], json.loads(row[0]["config"])
    store.batch_path(root, "nest", experiment, batch).unlink()
    shas = {}
    for t in store.FIRST_TABLES + ("runs",):
        src = store.batch_path(root, t, experiment, batch)
        tbl = pq.read_table(src)
        meta = json.loads(tbl.schema.metadata[store.META_KEY])
        for k in ("batch", "runs"):
            meta.pop(k)
        meta.update(config=config, config_hash=rid, schema_version=version, run_id=rid, experiment=experiment, table=t)
        if version == 1:
            for k in ("run_id", "experiment", "table"):
                meta.pop(k)
        md = {store.META_KEY: json.dumps(meta, sort_keys=True).encode()}
        dst = store.batch_path(root, t, experiment, rid)
        if t == "runs":
            tbl = tbl.drop_columns(list(store.FILE_COLUMNS.values()) + ["rows_nest", "sha256_nest"])
            tbl = tbl.set_column(tbl.schema.get_field_index("schema_version"), "schema_version",
                                 pa.array([version], pa.int64()))
            if version == 1:
                pq.write_table(tbl.drop_columns([store.HASH_COLUMNS[t2] for t2 in store.FIRST_TABLES])
                               .replace_schema_metadata(md), dst)
            else:
                for t2, sha in shas.items():
                    col = store.HASH_COLUMNS[t2]
                    tbl = tbl.set_column(tbl.schema.get_field_index(col), col, pa.array([sha], pa.string()))
                writing.write_runs(tbl.replace_schema_metadata({**md, store.SELF_HASH_KEY: b"0" * 64}), dst)
        elif version == 1:
            pq.write_table(tbl.replace_schema_metadata(md), dst)
        else:
            shas[t] = store.write_atomic(tbl.replace_schema_metadata(md), dst)
        src.unlink()
    return rid


def small_store(root: Path, sims) -> Path:
    """set2: 6 runs in batches of 1, 2, 1, 2; other: 2 runs in batches of 1."""
    first, _ = sims
    write(root, [[first["set2", 0]], [first["set2", 1], first["set2", 2]], [first["set2", 3]],
                 [first["set2", 4], first["set2", 5]], [first["other", 0]], [first["other", 1]]])
    return root


def legacy_store(root: Path, sims) -> Path:
    """set2: runs 0-1 in the per-run layout of schema version 2, runs 2-3 of version 1 (unchecked),
    runs 4-5 as batches of one run."""
    first, _ = sims
    names = write(root, [[first["set2", s]] for s in range(6)])
    for s, version in ((0, 2), (1, 2), (2, 1), (3, 1)):
        to_per_run(root, "set2", names[s], version)
    return root


def rerun_store(root: Path, sims) -> Path:
    """set2: runs 0-1 in one batch, run 2 in another; reruns of run 0 in a batch that readers take
    first and of run 1 in a batch they take last."""
    first, again = sims
    write(root, [[first["set2", 0], first["set2", 1]], [first["set2", 2]], [again["set2", 0]], [again["set2", 1]]],
          [None, None, EARLY, LATE])
    return root


def mixed_store(root: Path, sims) -> Path:
    """Every kind at once: set2 run 0 of the per-run layout v1, run 1 of v2, runs 2-3 and 4 in
    small batches, a rerun of run 3 taken first; other: runs 0 and 1 in batches of one."""
    first, again = sims
    names = write(root, [[first["set2", 0]], [first["set2", 1]], [first["set2", 2], first["set2", 3]],
                         [first["set2", 4]], [again["set2", 3]], [first["other", 0]], [first["other", 1]]],
                  [None, None, None, None, EARLY, None, None])
    to_per_run(root, "set2", names[0], 1)
    to_per_run(root, "set2", names[1], 2)
    return root


# ---------------------------------------------------------------------------------------------
# What a reader gets, and what a compacted store looks like.


def values(root) -> dict[str, pd.DataFrame]:
    """Every table through store.read (strict: nothing left out), in a canonical row order."""
    out = {}
    for t in store.TABLES:
        df = store.read(root, t, strict=True)
        if df["experiment"].dtype != _STR:
            df = df.astype({"experiment": str})
        # The order of sort_values by these columns (a stable sort by the last key, then the one
        # before, ...), in one numpy call.
        order = np.lexsort([df[k].to_numpy() for k in reversed(["experiment"] + SORT[t])])
        out[t] = df.take(order).reset_index(drop=True)
    return out


_STR = pd.Series([], dtype=str).dtype   # what astype(str) makes a column


def assert_same(a: dict, b: dict, drop=STORAGE) -> None:
    """Every table the same, exactly, storage columns aside. DataFrame.equals (same dtypes, values,
    NaN equal to NaN) is checked first, with the column names and dtypes and the index; where it
    finds a difference, pandas' assertion fails the test naming it (and decides a case the quick
    check is stricter on)."""
    for t in store.TABLES:
        x, y = a[t].drop(columns=[c for c in drop if c in a[t]]), b[t].drop(columns=[c for c in drop if c in b[t]])
        if (list(x.columns) == list(y.columns) and x.dtypes.equals(y.dtypes) and type(x.index) is type(y.index)
                and x.index.equals(y.index) and x.equals(y)):
            continue
        pd.testing.assert_frame_equal(x, y, check_exact=True, obj=t)


def run_keys(vals: dict) -> list[str]:
    return sorted(f"{e}/{r}" for e, r in zip(vals["runs"].experiment, vals["runs"].run_id))


def _runs_file_rows(root) -> list[tuple[Path, dict]]:
    """(runs file, row) for every row of every runs file, with the columns these checks read: the
    experiment (of the file's folder), run_id and the file_* columns the file has."""
    out = []
    for f in store.files(root, "runs"):
        pf = pq.ParquetFile(f)
        cols = ["run_id"] + [c for c in store.FILE_COLUMNS.values() if c in pf.schema_arrow.names]
        out += [(f, {"experiment": f.parent.name[11:], **r}) for r in pf.read(columns=cols).to_pylist()]
    return out


def runs_rows(root) -> pd.DataFrame:
    """Every row of every runs file: one per copy of a run (experiment, run_id, file_* columns)."""
    return pd.DataFrame([r for _, r in _runs_file_rows(root)],
                        columns=["experiment", "run_id", *store.FILE_COLUMNS.values()])


def files_of(root) -> dict:
    """Every file in the store (temporaries and the lock too) -> its (inode, mtime): what an
    untouched store keeps."""
    root = Path(root)
    return {str(p.relative_to(root)): (p.stat().st_ino, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


def held(row: dict) -> tuple:
    """The data tables a runs row's batch holds: those it names a file of (per-run layout: none
    named, the four tables of that layout)."""
    return tuple(t for t in store.HASHED if isinstance(row.get(store.FILE_COLUMNS[t]), str)) or store.FIRST_TABLES


def named(root) -> set:
    """The data files the runs rows name (per-run layout: the files of the run id)."""
    out = set()
    for f, r in _runs_file_rows(root):
        for t in held(r):
            out.add(r.get(store.FILE_COLUMNS[t]) or str(store.batch_path(root, t, f.parent.name[11:], f.stem)
                                                         .relative_to(root)))
    return out


def assert_compacted(root, clean: dict, runs_per_file: int) -> None:
    """``root`` holds the values ``clean``, one copy per run, in ceil(runs / runs_per_file)
    batches per experiment and set of tables held, nothing else (no leftover, temporary or lock
    file), verify clean."""
    root = Path(root)
    assert_same(values(root), clean)
    rows = runs_rows(root)
    keys = run_keys(clean)
    assert sorted(f"{e}/{r}" for e, r in zip(rows.experiment, rows.run_id)) == keys, "one copy of each run"
    per_exp: dict = {}
    for r in rows.to_dict("records"):
        per_exp.setdefault(r["experiment"], []).append(held(r))
    for exp, tables in per_exp.items():
        batches = {ts: math.ceil(tables.count(ts) / runs_per_file) for ts in set(tables)}
        for t in store.TABLES:
            want = sum(n for ts, n in batches.items() if t == "runs" or t in ts)
            assert len(store.files(root, t, exp)) == want, (t, exp, batches)
    data = {str(f.relative_to(root)) for t in store.HASHED for f in store.files(root, t)}
    assert data == named(root), "leftovers: data files no runs row names"
    assert store.temporaries(root) == []
    assert not (root / LOCK).exists()
    rep = store.verify(root)
    assert rep["complete"] == keys
    assert {k: v for k, v in rep.items() if k != "complete" and v} == {}


def python(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120, **kw)


# ---------------------------------------------------------------------------------------------
# 1. Values identical, one copy per run, ceil(runs / runs_per_file) files.


@pytest.mark.parametrize("runs_per_file, rewritten", [(1000, 8), (4, 8), (2, 4)])
def test_small_batches(sims, tmp_path, runs_per_file, rewritten):
    """With 2 runs per file the batches of 2 runs are full: left as they are."""
    root = small_store(tmp_path / "store", sims)
    clean = values(root)
    assert len(store.files(root, "runs", "set2")) == 4 and len(store.files(root, "runs", "other")) == 2
    res = store.compact(root, runs_per_file=runs_per_file)
    assert res["runs"] == rewritten
    assert_compacted(root, clean, runs_per_file)
    before = files_of(root)
    again = store.compact(root, runs_per_file=runs_per_file)
    assert files_of(root) == before, "a second compact rewrote a compacted store"
    assert (again["runs"], again["batches_after"], again["leftovers"]) == (0, 0, 0)


def test_per_run_layout(sims, tmp_path):
    root = legacy_store(tmp_path / "store", sims)
    ids = [sims[0]["set2", s].run_id for s in range(6)]
    assert {f.stem for f in store.files(root, "runs", "set2")} >= set(ids[:4])   # named by the run ids
    rep = store.verify(root)
    assert rep["unchecked"] == sorted(f"set2/{r} (no SHA-256 recorded: written before forage recorded them)"
                                      for r in ids[2:4])
    assert len(rep["complete"]) == 4 and not (rep["corrupt"] or rep["incomplete"] or rep["lost"])
    clean = values(root)
    assert sorted(clean["runs"].schema_version) == [1, 1, 2, 2, store.SCHEMA_VERSION, store.SCHEMA_VERSION]
    assert set(clean["nest"].run_id) == set(ids[4:])   # the per-run layout held no nest table
    assert store.compact(root)["runs"] == 6
    assert_compacted(root, clean, 1000)   # verify: every run complete (its hashes recorded) too
    assert not {f.stem for t in store.TABLES for f in store.files(root, t)} & set(ids)


@pytest.mark.parametrize("runs_per_file", [1000, 2])
def test_reruns(sims, tmp_path, runs_per_file):
    """Two copies of runs 0 and 1: one left, the one readers took (its created_at and wall_s).
    With 2 runs per file the batch of runs 0-1 is full but holds a copy readers do not take."""
    root = rerun_store(tmp_path / "store", sims)
    assert len(runs_rows(root)) == 5
    clean = values(root)
    first, again = sims
    wall = dict(zip(clean["runs"].run_id, clean["runs"].wall_s))
    assert wall[first["set2", 0].run_id] == again["set2", 0].tables["runs"]["wall_s"][0]   # EARLY: taken
    assert wall[first["set2", 1].run_id] == first["set2", 1].tables["runs"]["wall_s"][0]   # LATE: not taken
    store.compact(root, runs_per_file=runs_per_file)
    assert_compacted(root, clean, runs_per_file)


def test_one_experiment(sims, tmp_path):
    root = small_store(tmp_path / "store", sims)
    clean = values(root)
    other = {p: s for p, s in files_of(root).items() if "experiment=other" in p}
    res = store.compact(root, experiment="set2")
    assert res["runs"] == 6
    assert {p: s for p, s in files_of(root).items() if "experiment=other" in p} == other
    assert_same(values(root), clean)
    assert len(store.files(root, "robots", "set2")) == 1


def test_runs_per_file_must_be_positive(sims, tmp_path):
    root = small_store(tmp_path / "store", sims)
    before = files_of(root)
    with pytest.raises(ValueError, match="runs_per_file"):
        store.compact(root, runs_per_file=0)
    res = python("-m", "forage.store", "compact", str(root), "--runs-per-file", "0")
    assert res.returncode == 2, res
    assert "--runs-per-file" in res.stderr
    assert files_of(root) == before


# ---------------------------------------------------------------------------------------------
# 2. Killed at every file operation.

# Forks a child per request ("<root> <k> <runs_per_file>"); the child runs the command line's
# compact and exits at once, like a SIGKILL (no cleanup, no buffers), at its k-th os.replace /
# os.unlink / os.rename (k = 0: never), else prints the number of such calls it made.
CRASHER = r"""
import os, sys
from forage.store import cli
for line in sys.stdin:
    root, k, rpf = line.split()
    k = int(k)
    pid = os.fork()
    if pid == 0:
        calls = [0]
        def hooked(real):
            def call(*a, **kw):
                calls[0] += 1
                if calls[0] == k:
                    os._exit(9)
                return real(*a, **kw)
            return call
        os.replace, os.unlink, os.remove, os.rename = map(hooked, (os.replace, os.unlink, os.remove, os.rename))
        # A process that dies leaves its writes in the page cache: fsync changes nothing a reader of
        # the store sees after the kill (it matters only to a power cut), so the child skips it.
        os.fsync = lambda fd: None
        try:
            rc = cli.main(["compact", root, "--runs-per-file", rpf])
        except BaseException:
            import traceback
            traceback.print_exc()
            rc = 3
        sys.stdout.write(f"calls {calls[0]}\n")
        sys.stdout.flush()
        os._exit(rc)
    _, status = os.waitpid(pid, 0)
    sys.stdout.write(f"exit {os.waitstatus_to_exitcode(status)}\n")
    sys.stdout.flush()
"""


@pytest.fixture(scope="module")
def crasher():
    """``crash(*requests)``: (root, k, runs_per_file) each, sent at once (the crasher works on the
    next while this process checks the last), yielding (exit code, calls; None when killed)."""
    proc = subprocess.Popen([sys.executable, "-c", CRASHER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def result():
        calls = None
        while True:
            line = proc.stdout.readline()
            assert line, f"the crasher died (exit {proc.poll()})"
            if line.startswith("calls "):
                calls = int(line.split()[1])
            elif line.startswith("exit "):
                return int(line.split()[1]), calls

    def crash(*requests):
        proc.stdin.write("".join(f"{root} {k} {rpf}\n" for root, k, rpf in requests))
        proc.stdin.flush()
        pending = len(requests)
        try:
            while pending:
                got = result()
                pending -= 1
                yield got
        finally:  # a check failed: read the rest, so the next test's answers are its own
            for _ in range(pending):
                result()

    yield crash
    proc.stdin.close()
    proc.wait(timeout=30)


def _after_kill(root: Path, clean: dict, runs_per_file: int) -> dict:
    """Checks of a store whose compact was killed, then compacted again: what the kill left."""
    left = {"copies": len(runs_rows(root)), "lock": (root / LOCK).exists(), "temporaries": len(store.temporaries(root)),
            "leftovers": len({str(f.relative_to(root)) for t in store.HASHED for f in store.files(root, t)}
                             - named(root))}
    assert_same(values(root), clean)   # nothing lost, nothing read twice
    rep = store.verify(root)
    assert sorted(rep["complete"] + [u.split(" ")[0] for u in rep["unchecked"]]) == run_keys(clean)
    assert not (rep["corrupt"] or rep["incomplete"] or rep["lost"]), rep
    store.compact(root, runs_per_file=runs_per_file)   # takes over the dead compact's lock
    assert_compacted(root, clean, runs_per_file)
    return left


# (runs_per_file, n, k) -> what a kill at file operation k of n left, for the kills whose checks
# passed in this session. The mixed store is built the same way in every test (its batch names
# aside), so the kill at k of a compact with the same runs_per_file and n is the same kill: the
# every 7th test and the every one test with 2 runs per file check each k once between them.
_KILLS_PASSED: dict = {}


def _kill_everywhere(sims, tmp_path: Path, crash, runs_per_file: int, every: int) -> None:
    """Kill a compact of the mixed store at every ``every``-th of the n file operations a whole
    compact makes (and at the last), check the store after each kill and compact it again (a k
    whose kill passed these checks earlier in the session, in another test: its result taken)."""
    base = mixed_store(tmp_path / "base", sims)
    clean = values(base)
    assert len(clean["runs"]) == 7 and len(runs_rows(base)) == 8
    whole = tmp_path / "whole"
    shutil.copytree(base, whole)
    [(rc, n)] = crash((whole, 0, runs_per_file))
    assert rc == 0 and n and n > 20, (rc, n)
    assert_compacted(whole, clean, runs_per_file)
    ks = sorted(set(range(1, n + 1, every)) | {n})
    seen = [_KILLS_PASSED[runs_per_file, n, k] for k in ks if (runs_per_file, n, k) in _KILLS_PASSED]
    ks = [k for k in ks if (runs_per_file, n, k) not in _KILLS_PASSED]
    for k in ks:
        shutil.copytree(base, tmp_path / f"k{k}")
    for k, (rc, _) in zip(ks, crash(*((tmp_path / f"k{k}", k, runs_per_file) for k in ks))):
        root = tmp_path / f"k{k}"
        assert rc == 9, f"compact killed at file operation {k} of {n} exited {rc}"
        try:
            seen.append(_after_kill(root, clean, runs_per_file))
        except AssertionError as e:
            raise AssertionError(f"compact killed at file operation {k} of {n}: {e}") from e
        _KILLS_PASSED[runs_per_file, n, k] = seen[-1]
        shutil.rmtree(root)
    # The kills hit every kind of state: a temporary file, a new batch without its runs file, two
    # copies of runs, old batches half removed, the lock left behind.
    assert any(s["temporaries"] for s in seen)
    assert any(s["leftovers"] for s in seen)
    assert any(s["copies"] > 8 for s in seen) and any(s["copies"] < 8 for s in seen)
    assert all(s["lock"] for s in seen)


def test_killed_at_file_operations(sims, tmp_path, crasher):
    """Every 7th file operation (7 and the 6 files of a batch, or the 5 of one without nest, are
    coprime: each kind of file is hit, in writing and in removing); every one: the slow test below."""
    _kill_everywhere(sims, tmp_path, crasher, 2, every=7)


@pytest.mark.slow
@pytest.mark.parametrize("runs_per_file", [2, 1000])
def test_killed_at_every_file_operation(sims, tmp_path, crasher, runs_per_file):
    _kill_everywhere(sims, tmp_path, crasher, runs_per_file, every=1)


# Forks a child per request ("<root> <runs_per_file>") that runs the command line's compact
# (``python -m forage.store compact``: forage.store.cli.main, with forage already imported, so a
# delay counts from the start of compact, not of an interpreter); prints "pid <pid>" as soon as the
# child exists, then "exit <status>" (-9: SIGKILLed) when it is gone.
KILLABLE = r"""
import os, sys
from forage.store import cli
for line in sys.stdin:
    root, rpf = line.split()
    pid = os.fork()
    if pid == 0:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
        try:
            rc = cli.main(["compact", root, "--runs-per-file", rpf])
        except BaseException:
            rc = 3
        os._exit(rc)
    sys.stdout.write(f"pid {pid}\n")
    sys.stdout.flush()
    _, status = os.waitpid(pid, 0)
    sys.stdout.write(f"exit {os.waitstatus_to_exitcode(status)}\n")
    sys.stdout.flush()
"""


@pytest.mark.slow
def test_sigkill_at_random_times(sims, tmp_path):
    """The command line's compact SIGKILLed after seeded random delays (within the time a whole
    compact takes), then compacted again (the deterministic version, at every file operation, is
    the test above)."""
    base = mixed_store(tmp_path / "base", sims)
    clean = values(base)
    proc = subprocess.Popen([sys.executable, "-c", KILLABLE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def start(root: Path) -> int:
        proc.stdin.write(f"{root} 2\n")
        proc.stdin.flush()
        line = proc.stdout.readline()
        assert line.startswith("pid "), f"the compact server died (exit {proc.poll()}): {line!r}"
        return int(line.split()[1])

    def status() -> int:
        line = proc.stdout.readline()
        assert line.startswith("exit "), f"the compact server died (exit {proc.poll()}): {line!r}"
        return int(line.split()[1])

    try:
        shutil.copytree(base, tmp_path / "timed")
        t0 = time.perf_counter()
        start(tmp_path / "timed")
        assert status() == 0
        took = time.perf_counter() - t0
        assert_compacted(tmp_path / "timed", clean, 2)
        rng = np.random.default_rng(20)
        killed = 0
        for i in range(12):
            root = tmp_path / f"r{i}"
            shutil.copytree(base, root)
            pid = start(root)
            time.sleep(float(rng.uniform(0.1, 1.0)) * took)
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:   # finished before the delay ran out, and reaped
                pass
            killed += status() == -signal.SIGKILL
            _after_kill(root, clean, 2)
        assert killed, "no compact was killed before it finished"
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)


# ---------------------------------------------------------------------------------------------
# 3. A sweep writing meanwhile.


def _digest(root: Path, batch: str, experiment: str = "set2") -> dict:
    out = {}
    for t in store.TABLES:
        p = store.batch_path(root, t, experiment, batch)
        if p.exists():
            out[t] = (p.stat().st_ino, p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def _one_run(vals: dict, run_id: str, keep: bool) -> dict:
    return {t: df[(df.run_id == run_id) == keep].reset_index(drop=True) for t, df in vals.items()}


def test_batch_written_during_compact_survives(sims, tmp_path, monkeypatch):
    root = small_store(tmp_path / "store", sims)
    clean = values(root)
    new = sims[0]["set2", 6]
    got = {}
    real = maintenance.remove_batch

    def remove_batch(root_, exp, name):   # set2's new batches are written, its old ones about to go
        if exp == "set2" and not got:
            got["name"] = store.write_batch(root, [new])
            got["files"] = _digest(root, got["name"])
            got["values"] = _one_run(values(root), new.run_id, True)
        return real(root_, exp, name)

    monkeypatch.setattr(maintenance, "remove_batch", remove_batch)
    store.compact(root, runs_per_file=4)
    assert got, "compact removed no batch"
    assert len(got["files"]) == len(store.TABLES) and _digest(root, got["name"]) == got["files"]
    after = values(root)
    assert_same(_one_run(after, new.run_id, False), clean)
    assert_same(_one_run(after, new.run_id, True), got["values"])
    monkeypatch.undo()
    assert store.verify(root)["complete"] == sorted(run_keys(clean) + [f"set2/{new.run_id}"])
    store.compact(root, runs_per_file=4)
    assert_compacted(root, after, 4)


# A sweep in another process, paused after its data files, before its runs file.
WRITER = r"""
import pickle, sys
from forage import store
from forage.store import writing
real = writing.write_runs
def paused(table, path):
    print("data files written", flush=True)
    sys.stdin.readline()
    real(table, path)
writing.write_runs = paused
with open(sys.argv[2], "rb") as fh:
    batch = pickle.load(fh)
print(store.write_batch(sys.argv[1], batch), flush=True)
"""


def test_batch_half_written_during_compact_survives(sims, tmp_path):
    root = small_store(tmp_path / "store", sims)
    clean = values(root)
    new = sims[0]["set2", 6]
    ref = tmp_path / "ref"
    write(ref, [[new]])
    expected = _one_run(values(ref), new.run_id, True)
    (tmp_path / "batch.pkl").write_bytes(pickle.dumps([new]))
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(root), str(tmp_path / "batch.pkl")],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline() == "data files written\n"
        half = {p: s for p, s in files_of(root).items() if f"-{writer.pid}-" in p}
        assert len(half) == len(store.HASHED) and not any(p.startswith("runs") for p in half)
        res = python("-m", "forage.store", "compact", str(root), "--runs-per-file", "4")
        assert res.returncode == 0, res.stderr
        assert {p: s for p, s in files_of(root).items() if f"-{writer.pid}-" in p} == half
        assert len(store.files(root, "runs", "set2")) == 2   # the others were compacted meanwhile
        writer.stdin.write("\n")
        writer.stdin.flush()
        name = writer.stdout.readline().strip()
        assert writer.wait(timeout=60) == 0
    finally:
        if writer.poll() is None:
            writer.kill()
    assert f"-{writer.pid}-" in name
    after = values(root)
    assert_same(_one_run(after, new.run_id, False), clean)
    assert_same(_one_run(after, new.run_id, True), expected)
    assert store.run_status(root, "set2", new.run_id) == "complete"
    store.compact(root, runs_per_file=4)
    assert_compacted(root, after, 4)


def test_new_batch_is_a_live_writers_until_its_runs_file(sims, tmp_path, monkeypatch):
    """A cleaner in compact's own process (runs.execute in another thread removes the orphans of
    dead writers first) between a new batch's data files and its runs file leaves them alone."""
    root = small_store(tmp_path / "store", sims)
    clean = values(root)
    cleaned = []
    real = writing.write_runs

    def write_runs(table, path):
        if not cleaned:
            cleaned.append(store.clean_orphans(root))
        real(table, path)

    monkeypatch.setattr(writing, "write_runs", write_runs)
    store.compact(root)
    assert cleaned == [[]]
    assert_compacted(root, clean, 1000)


def test_leftover_finished_after_the_scan_is_kept(sims, tmp_path, monkeypatch):
    """A batch whose runs file lands between compact's scan and its removing the leftovers of dead
    writers (its writer exited meanwhile) keeps its data files."""
    root = small_store(tmp_path / "store", sims)
    clean = values(root)
    late = f"b20000101T000000-{store.HOST}-4194305-0000late"   # a dead writer's, of a run complete elsewhere
    write(root, [[sims[0]["set2", 0]]], [late])
    runs_file = store.batch_path(root, "runs", "set2", late)
    aside = tmp_path / "late.parquet"
    os.replace(runs_file, aside)
    real = maintenance.scan

    def scan(*a, **kw):
        found = real(*a, **kw)
        if a[1:2] == (["set2"],) and aside.exists():   # compact's scan of set2
            assert any(lo.path.stem == late and not lo.alive for lo in found.leftovers)
            os.replace(aside, runs_file)
        return found

    monkeypatch.setattr(maintenance, "scan", scan)
    store.compact(root)
    assert not aside.exists()
    assert sorted(_digest(root, late)) == sorted(store.TABLES)
    rep = store.verify(root)
    assert not (rep["lost"] or rep["incomplete"] or rep["corrupt"]), rep
    assert_same(values(root), clean)
    monkeypatch.undo()
    store.compact(root)
    assert_compacted(root, clean, 1000)


# ---------------------------------------------------------------------------------------------
# 4. The lock.


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", ""])
    proc.wait()
    return proc.pid


@pytest.mark.parametrize("holder", ["this process", "another host"])
def test_a_held_lock_stops_compact(sims, tmp_path, holder):
    root = small_store(tmp_path / "store", sims)
    lock = root / LOCK
    text = f"{store.HOST} {os.getpid()} {time.time():.0f}\n" if holder == "this process" else \
        f"elsewhere-{store.HOST} {_dead_pid()} {time.time():.0f}\n"
    lock.write_text(text)
    before = files_of(root)
    with pytest.raises(store.StoreError, match=re.escape(str(lock))):
        store.compact(root)
    res = python("-m", "forage.store", "compact", str(root))
    assert res.returncode == 1, res
    assert str(lock) in res.stderr
    assert files_of(root) == before and lock.read_text() == text


@pytest.mark.parametrize("content", ["dead pid", "empty, old"])
def test_a_stale_lock_is_taken_over(sims, tmp_path, content):
    """The lock of a dead compact on this host, or one that was created and never written (a
    compact killed at once): compact takes it over and removes it when done."""
    root = small_store(tmp_path / "store", sims)
    clean = values(root)
    lock = root / LOCK
    lock.write_text(f"{store.HOST} {_dead_pid()} {time.time():.0f}\n" if content == "dead pid" else "")
    if content == "empty, old":
        os.utime(lock, (time.time() - 3600, time.time() - 3600))
    store.compact(root)
    assert_compacted(root, clean, 1000)


def test_a_fresh_empty_lock_is_held(sims, tmp_path):
    """An empty lock just created is a compact between creating it and writing its line."""
    root = small_store(tmp_path / "store", sims)
    (root / LOCK).write_text("")
    with pytest.raises(store.StoreError, match=re.escape(str(root / LOCK))):
        store.compact(root)
