"""Store integrity (issue 12): checksums end to end, damage reported and refused, verify --repair.

One tiny store (two runs of 5 s) is written once through runs.execute; every test damages a
private copy of it (a fresh root per case, so no per-process cache can hide the damage). Damage
is what disks, copies and sync tools do: a flipped bit, a truncated file, a zeroed block, two
files swapped between runs, a file of another run copied in. The claim checked: every damage is
reported by ``verify`` (naming the run and the file) and refused by ``read``, or leaves the
values a reader gets unchanged; none is silent.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from forage import runs, store
from forage.config import config_hash

TINY = ("+experiment=set2", "timing.duration=5", "timing.search_time=2", "swarm.robots=3", "swarm.objects=[3,3]")
SEEDS = (0, 1)
SORT = {"runs": ["run_id"], "robots": ["run_id", "robot"], "events": ["run_id", "seq"],
        "trajectories": ["run_id", "step", "robot"], "objects": ["run_id", "step", "object", "kind"], "nest": ["run_id", "step"]}
VOLATILE = ["created_at", "wall_s", "command", "git_revision", "git_dirty", "versions", "forage_version",
            *store.STORAGE_COLUMNS]
FLIPS_PER_TABLE = 40


def values(root, **kw) -> dict[str, pd.DataFrame]:
    """What a reader gets: every table through store.read, in a canonical row order."""
    out = {}
    for t in store.TABLES:
        df = store.read(root, t, **kw)
        out[t] = df.astype({"experiment": str}).sort_values(SORT[t], ignore_index=True)
    return out


def without(vals: dict, run_id: str) -> dict:
    return {t: df[df.run_id != run_id].reset_index(drop=True) for t, df in vals.items()}


def assert_same(a: dict, b: dict, drop=()) -> None:
    for t in store.TABLES:
        x, y = a[t].drop(columns=[c for c in drop if c in a[t]]), b[t].drop(columns=[c for c in drop if c in b[t]])
        pd.testing.assert_frame_equal(x, y, check_exact=True, obj=t)


def as_legacy(root, experiment: str, run_id: str) -> None:
    """Rewrite a run (a batch of its own) as forage wrote it before issue 12: one file per table
    named by its run id, no page checksums, no sha256_* or file_* columns, no forage_sha256,
    metadata naming only the config and its hash, schema_version 1; no nest table (issue 19)."""
    batch = store.run_path(root, "runs", experiment, run_id).stem
    config = json.loads(pq.read_table(store.batch_path(root, "runs", experiment, batch)).column("config")[0].as_py())
    store.batch_path(root, "nest", experiment, batch).unlink()
    for t in ("runs",) + store.FIRST_TABLES:
        src = store.batch_path(root, t, experiment, batch)
        tbl = pq.read_table(src)
        meta = json.loads(tbl.schema.metadata[store.META_KEY])
        for k in ("run_id", "experiment", "table", "batch", "runs"):
            meta.pop(k, None)
        meta.update(schema_version=1, config_hash=run_id, config=config)
        if t == "runs":
            tbl = tbl.drop_columns(list(store.STORAGE_COLUMNS) + ["rows_nest"])
            i = tbl.schema.get_field_index("schema_version")
            tbl = tbl.set_column(i, "schema_version", pa.array([1], pa.int64()))
        pq.write_table(tbl.replace_schema_metadata({store.META_KEY: json.dumps(meta, sort_keys=True).encode()}),
                       store.batch_path(root, t, experiment, run_id))
        src.unlink()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, compose):
    """(root, run_ids, values): the clean store, never modified."""
    root = tmp_path_factory.mktemp("integrity") / "store"
    # One batch per run (max_batch=1), so a damaged file damages one run; a shared batch file is
    # tested on its own (test_damage_to_a_shared_batch_file_names_every_run_it_holds).
    assert [o.status for o in runs.execute([compose(*TINY, f"seed={s}", f"store.root={root}") for s in SEEDS],
                                           max_batch=1)] == \
        ["done"] * len(SEEDS)
    ids = [config_hash(compose(*TINY, f"seed={s}")) for s in SEEDS]
    vals = values(root)
    assert all(len(vals[t]) > 0 for t in store.TABLES), {t: len(v) for t, v in vals.items()}
    return root, ids, vals


@pytest.fixture
def fresh(tiny, tmp_path):
    """``fresh(name) -> root``: a private copy of the tiny store."""
    def copy(name="store"):
        dst = tmp_path / name
        shutil.copytree(tiny[0], dst)
        return dst
    return copy


def _flip(path: Path, bit: int) -> None:
    data = bytearray(path.read_bytes())
    data[bit // 8] ^= 1 << (bit % 8)
    path.write_bytes(bytes(data))


def _reported(rep: dict, run_id: str, path: Path) -> bool:
    return any(e.startswith(f"set2/{run_id} (") and str(path) in e for e in rep["corrupt"])


# ---------------------------------------------------------------------------------------------
# What is written.


def test_hashes_are_those_of_the_files_and_the_runs_file_checks_itself(tiny):
    root, ids, _ = tiny
    for rid in ids:
        runs_file = store.run_path(root, "runs", "set2", rid)
        [row] = [r for r in pq.read_table(runs_file).to_pylist() if r["run_id"] == rid]
        for t in store.HASHED:
            f = store.run_path(root, t, "set2", rid)
            assert f == root / row[f"file_{t}"] and f.name == runs_file.name  # the manifest names it
            assert row[f"sha256_{t}"] == hashlib.sha256(f.read_bytes()).hexdigest()
            meta = json.loads(pq.read_metadata(f).metadata[b"forage"])
            assert (meta["batch"], meta["experiment"], meta["table"]) == (runs_file.stem, "set2", t)
        # The documented recipe: the runs file's bytes, with its own hash read as 64 zeros.
        data = runs_file.read_bytes()
        own = pq.read_metadata(pa.BufferReader(data)).metadata[b"forage_sha256"]
        assert data.count(own) == 1
        assert hashlib.sha256(data.replace(own, b"0" * 64)).hexdigest().encode() == own


def test_pages_carry_checksums(tiny, fresh):
    """The last byte of a float column chunk is in a data page's body: with the CRC it is caught
    by pyarrow itself, without the store's hashes (the same flip in a file without page
    checksums decodes to other numbers)."""
    root = fresh()
    f = store.run_path(root, "trajectories", "set2", tiny[1][0])
    md = pq.read_metadata(f)
    col = md.row_group(0).column(md.schema.names.index("x"))
    last = (col.dictionary_page_offset or col.data_page_offset) + col.total_compressed_size - 1
    _flip(f, 8 * last)
    with pytest.raises(OSError, match="CRC"):
        pq.read_table(f, page_checksum_verification=True)
    plain = root / "plain.parquet"
    pq.write_table(pq.read_table(store.run_path(tiny[0], "trajectories", "set2", tiny[1][0])), plain)
    pmd = pq.read_metadata(plain).row_group(0).column(md.schema.names.index("x"))
    _flip(plain, 8 * ((pmd.dictionary_page_offset or pmd.data_page_offset) + pmd.total_compressed_size - 1))
    pq.read_table(plain, page_checksum_verification=True)  # no CRC to fail


def test_a_run_written_twice_reads_once(tiny, fresh):
    """Two sweeps writing one run (or a rerun after a repair) leave two copies in two batches:
    ``read`` returns it once, from the first copy in the runs files' order, and the same rows."""
    _, ids, clean = tiny
    root = fresh()
    rid = ids[0]
    tables = {}
    for t in store.TABLES:
        df = store.read(root, t, filters=[("run_id", "==", rid)])
        tables[t] = {c: df[c].to_numpy() if df[c].dtype.kind in "fiub" else df[c].tolist() for c in store.SCHEMAS[t].names
                     if c not in store.OPTIONAL.get(t, ())}   # runs of no algorithm=threshold: none of them
    first = store.run_path(root, "runs", "set2", rid)
    second = store.batch_path(root, "runs", "set2", store.write_run(root, "set2", rid, tables, {"command": "again"}))
    assert first != second and len(pd.read_parquet(root / "runs")) == len(ids) + 1  # a folder read sees both
    assert store.run_path(root, "runs", "set2", rid) == min(first, second)
    assert_same(values(root), clean, drop=VOLATILE)
    assert store.verify(root)["complete"] == sorted(f"set2/{r}" for r in ids)
    # Damage to the copy readers take: they take the other one, and verify names the damaged one.
    taken = store.run_path(root, "events", "set2", rid)
    _flip(taken, 8 * (taken.stat().st_size // 2))
    assert store.run_path(root, "events", "set2", rid) != taken
    assert_same(values(root), clean, drop=VOLATILE)
    rep = store.verify(root)
    assert any(e.startswith(f"set2/{rid} (events file {taken}") and "superseded by" in e for e in rep["corrupt"])


def test_damage_to_a_shared_batch_file_names_every_run_it_holds(tiny, tmp_path, compose):
    root = tmp_path / "store"
    runs.execute([compose(*TINY, f"seed={s}", f"store.root={root}") for s in SEEDS])  # one batch
    [f] = (root / "trajectories").glob("experiment=set2/*.parquet")
    _flip(f, 8 * (f.stat().st_size // 2))
    rep = store.verify(root)
    assert sorted(e.split(" ")[0] for e in rep["corrupt"]) == sorted(f"set2/{r}" for r in tiny[1])
    assert all(str(f) in e for e in rep["corrupt"])
    assert store.read(root, "runs").empty
    dest, moved = store.repair(root)
    assert len(moved) == len(store.TABLES) and store.verify(root) == dict.fromkeys(rep, [])
    outcomes = runs.execute([compose(*TINY, f"seed={s}", f"store.root={root}") for s in SEEDS])
    assert [o.status for o in outcomes] == ["done", "done"]
    assert_same(values(root), tiny[2], drop=VOLATILE)


# ---------------------------------------------------------------------------------------------
# Damage: reported, refused, never silent.


def _sorted(df: pd.DataFrame, table: str) -> pd.DataFrame:
    return df.astype({"experiment": str}).sort_values(SORT[table], ignore_index=True)


def _flipped(path: Path, bit: int):
    """Flip ``bit`` of ``path`` in place, and a function restoring the file, bytes and mtime (so
    the restored run is the one a reader may have cached as complete)."""
    data, st = path.read_bytes(), path.stat()
    _flip(path, bit)

    def restore():
        path.write_bytes(data)
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    return restore


def test_single_bit_flips_are_reported_and_refused(tiny, fresh, caplog):
    """FLIPS_PER_TABLE seeded random single-bit flips in each table's files: each one is reported
    by verify (naming the run and the file) and its run left out of the table's read (of every
    table's: test_damage_*), the other run's values unchanged. (Every byte is under a SHA-256, so
    no flip can be harmless.)"""
    _, ids, clean = tiny
    root = fresh()
    rng = np.random.default_rng(12)
    seen = Counter()
    for t in store.TABLES:
        for _ in range(FLIPS_PER_TABLE):
            rid = ids[int(rng.integers(len(ids)))]
            f = store.run_path(root, t, "set2", rid)
            bit = int(rng.integers(f.stat().st_size * 8))
            restore = _flipped(f, bit)
            rep = store.verify(root)
            assert _reported(rep, rid, f), f"silent flip of bit {bit} of {t} of run {rid}: {rep}"
            assert rep["complete"] == sorted(f"set2/{r}" for r in ids if r != rid)
            caplog.clear()
            with caplog.at_level(logging.WARNING, logger="forage.store"):
                got = _sorted(store.read(root, t), t)
            assert str(f) in caplog.text
            pd.testing.assert_frame_equal(got, without(clean, rid)[t], check_exact=True, obj=t)
            restore()
            seen[t] += 1
    assert sum(seen.values()) == len(store.TABLES) * FLIPS_PER_TABLE >= 200
    assert store.verify(root)["complete"] == sorted(f"set2/{r}" for r in ids)


def test_flips_in_a_store_without_checksums_can_be_silent(tiny, fresh):
    """The flip test has power: in the same store written as before issue 12 (no hashes, no page
    checksums), some flips in data pages change the values a reader gets while verify finds
    nothing wrong."""
    _, ids, clean = tiny
    root = fresh()
    for rid in ids:
        as_legacy(root, "set2", rid)
    rng = np.random.default_rng(3)
    silent = 0
    f = store.run_path(root, "trajectories", "set2", ids[0])
    md = pq.read_metadata(f)
    first = min(md.row_group(0).column(i).dictionary_page_offset or md.row_group(0).column(i).data_page_offset
                for i in range(md.num_columns))
    end = f.stat().st_size - 8 - md.serialized_size  # the footer starts here
    for _ in range(30):
        restore = _flipped(f, int(rng.integers(8 * first, 8 * end)))
        rep = store.verify(root)
        if not (rep["corrupt"] or rep["incomplete"] or rep["lost"]):
            got = _sorted(store.read(root, "trajectories"), "trajectories")
            silent += not got.equals(clean["trajectories"])
        restore()
    assert silent > 0


def _damage(root, kind: str, table: str, ids: list[str]) -> list[str]:
    """Damage ``table`` of run ids[1] (and ids[0] for swap); return the runs it damages."""
    a, b = (store.run_path(root, table, "set2", r) for r in ids)
    if kind == "truncate":
        b.write_bytes(b.read_bytes()[: b.stat().st_size // 2])
    elif kind == "zero-block":
        data = bytearray(b.read_bytes())
        at = len(data) // 3
        data[at:at + 512] = bytes(len(data[at:at + 512]))
        b.write_bytes(bytes(data))
    elif kind == "swap":
        da, db = a.read_bytes(), b.read_bytes()
        a.write_bytes(db)
        b.write_bytes(da)
        return list(ids)
    elif kind == "copy-in":
        shutil.copyfile(a, b)
    return [ids[1]]


@pytest.mark.parametrize("table", store.TABLES)
@pytest.mark.parametrize("kind", ["truncate", "zero-block", "swap", "copy-in"])
def test_damage_is_reported_and_refused(tiny, fresh, kind, table, capsys, caplog):
    _, ids, clean = tiny
    root = fresh()
    damaged = _damage(root, kind, table, ids)
    assert store.main(["verify", str(root)]) == 1
    out = capsys.readouterr().out
    expected = clean
    for rid in damaged:
        f = store.run_path(root, table, "set2", rid)
        assert f"corrupt: set2/{rid} (" in out and str(f) in out, out
        assert store.run_status(root, "set2", rid) == "corrupt"
        expected = without(expected, rid)
    with caplog.at_level(logging.WARNING, logger="forage.store"):
        got = values(root)  # every table leaves the damaged runs out
    assert all(rid in caplog.text for rid in damaged)
    assert_same(got, expected)
    with pytest.raises(store.StoreError, match=f"strict.*{damaged[0]}"):
        store.read(root, table, strict=True)


# Each table once, each kind of damage once.
@pytest.mark.parametrize("kind,table", [("flip", "events"), ("truncate", "runs"), ("zero-block", "robots"),
                                        ("swap", "trajectories"), ("copy-in", "objects")])
def test_repair_then_rerun_gives_the_clean_values(tiny, fresh, compose, kind, table, capsys):
    _, ids, clean = tiny
    root = fresh()
    if kind == "flip":
        f = store.run_path(root, table, "set2", ids[1])
        _flip(f, 8 * (f.stat().st_size // 2))
        damaged = [ids[1]]
    else:
        damaged = _damage(root, kind, table, ids)
    assert store.main(["verify", "--repair", str(root)]) == 0
    out = capsys.readouterr().out
    moved = [ln for ln in out.splitlines() if ln.startswith("moved: ")]
    assert len(moved) == len(store.TABLES) * len(damaged) and all(f" -> {root / store.QUARANTINE}/" in ln for ln in moved)
    kept = list((root / store.QUARANTINE).glob("*/*/experiment=set2/*.parquet"))
    assert len(kept) == len(store.TABLES) * len(damaged)  # moved aside, never deleted
    assert store.verify(root)["complete"] == sorted(f"set2/{r}" for r in ids if r not in damaged)
    outcomes = runs.execute([compose(*TINY, f"seed={s}", f"store.root={root}") for s in SEEDS], max_batch=1)
    assert [o.status for o in outcomes] == ["done" if o.run_id in damaged else "skipped" for o in outcomes]
    assert store.main(["verify", str(root)]) == 0
    assert_same(values(root), clean, drop=VOLATILE)


def test_a_rerun_without_repair_redoes_a_corrupt_run(tiny, fresh, compose):
    _, ids, clean = tiny
    root = fresh()
    f = store.run_path(root, "events", "set2", ids[0])
    _flip(f, 8 * (f.stat().st_size // 2))
    outcomes = runs.execute([compose(*TINY, f"seed={s}", f"store.root={root}") for s in SEEDS], max_batch=1)
    assert [o.status for o in outcomes] == ["done", "skipped"]
    assert_same(values(root), clean, drop=VOLATILE)
    # The damaged copy stays (nothing is deleted) and is named until it is moved aside.
    [entry] = store.verify(root)["corrupt"]
    assert entry.startswith(f"set2/{ids[0]} (events file {f}") and "superseded by" in entry
    assert store.main(["verify", "--repair", str(root)]) == 0
    assert_same(values(root), clean, drop=VOLATILE)


def test_cli_flip_verify_repair_rerun(tiny, fresh, forage_cli, capsys):
    """The issue's acceptance path, as a user types it (on a copy of a store the sweep's code path
    wrote; the rerun is the sweep that would have written it)."""
    _, ids, clean = tiny
    root = fresh()
    f = store.run_path(root, "events", "set2", ids[1])
    _flip(f, 8 * (f.stat().st_size // 3) + 5)
    verify = [sys.executable, "-m", "forage.store", "verify", str(root)]
    res = subprocess.run(verify, capture_output=True, text=True)
    assert res.returncode == 1
    [line] = [ln for ln in res.stdout.splitlines() if ln.startswith("corrupt: ")]
    assert line.startswith(f"corrupt: set2/{ids[1]} (events file {f}: SHA-256 ")
    assert store.main(["verify", "--repair", str(root)]) == 0
    assert f"moved: {f} -> {root / store.QUARANTINE}" in capsys.readouterr().out
    rerun = forage_cli(*TINY, "-m", "seed=range(2)", f"store.root={root}", cwd=root.parent)
    log = rerun.stdout + rerun.stderr
    assert log.count(") written to") == 1 and log.count(") already complete in") == 1
    assert store.main(["verify", str(root)]) == 0
    assert_same(values(root), clean, drop=VOLATILE)


# ---------------------------------------------------------------------------------------------
# Stores written before the hashes were recorded.


def test_older_store_reads_verifies_unchecked_and_upgrades(tiny, fresh, capsys):
    _, ids, clean = tiny
    root = fresh()
    for rid in ids:
        as_legacy(root, "set2", rid)
    data_files = {f: f.read_bytes() for t in store.HASHED for f in (root / t).glob("*/*.parquet")}
    rep = store.verify(root)
    assert sorted(e.split(" ")[0] for e in rep["unchecked"]) == sorted(f"set2/{r}" for r in ids)
    assert rep["complete"] == rep["corrupt"] == rep["incomplete"] == []
    assert store.main(["verify", str(root)]) == 0
    assert f"`python -m forage.store upgrade {root}`" in capsys.readouterr().out
    assert all(store.run_status(root, "set2", r) == "complete" for r in ids)
    legacy_cols = ["schema_version", "rows_nest"] + list(store.STORAGE_COLUMNS)
    assert_same(values(root), clean | {"nest": clean["nest"].iloc[:0]}, drop=legacy_cols)  # no nest before issue 19
    assert values(root)["runs"][list(store.HASH_COLUMNS.values())].isna().all().all()

    # One run damaged before the upgrade in a way its footer shows: refused, the other upgraded.
    bad = store.run_path(root, "objects", "set2", ids[1])
    bad.write_bytes(bad.read_bytes()[:-10])
    assert store.main(["upgrade", str(root)]) == 1
    out = capsys.readouterr().out
    assert f"upgraded: set2/{ids[0]}" in out and f"refused: set2/{ids[1]} (objects file {bad}: footer unreadable" in out
    assert {f: f.read_bytes() for f in data_files} == data_files | {bad: bad.read_bytes()}  # only runs rewritten
    rep = store.verify(root)
    assert rep["complete"] == [f"set2/{ids[0]}"] and rep["corrupt"][0].startswith(f"set2/{ids[1]} (")
    got = values(root)
    assert_same(without(got, ids[1]), without(clean | {"nest": clean["nest"].iloc[:0]}, ids[1]), drop=legacy_cols)
    assert got["runs"].set_index("run_id").loc[ids[0], "sha256_robots"] == \
        hashlib.sha256(data_files[store.run_path(root, "robots", "set2", ids[0])]).hexdigest()
    # Upgraded: now a flip anywhere is caught.
    f = store.run_path(root, "robots", "set2", ids[0])
    _flip(f, 8 * (f.stat().st_size // 2))
    assert _reported(store.verify(root), ids[0], f)
    assert store.main(["upgrade", str(root)]) == 1  # a corrupt run is never re-blessed
    assert _reported(store.verify(root), ids[0], f)


def test_older_file_with_damaged_pages_is_left_out_by_read(tiny, fresh, caplog):
    """Without hashes or page checksums, damage shows only when the pages are decoded: read
    leaves the run out then (strict: raises), naming the file."""
    _, ids, clean = tiny
    root = fresh()
    as_legacy(root, "set2", ids[0])
    f = store.run_path(root, "events", "set2", ids[0])
    md = pq.read_metadata(f)
    b = bytearray(f.read_bytes())
    start = md.row_group(0).column(0).data_page_offset
    b[start:start + 64] = bytes(x ^ 0xFF for x in b[start:start + 64])  # a page header
    f.write_bytes(bytes(b))
    with pytest.raises(store.StoreError, match=str(f)):
        store.read(root, "events", strict=True)
    with caplog.at_level(logging.WARNING, logger="forage.store"):
        events = store.read(root, "events")
    assert str(f) in caplog.text and set(events.run_id) == {ids[1]}
    assert _reported(store.verify(root), ids[0], f)


# ---------------------------------------------------------------------------------------------
# The pipelines: a corrupt run fails the figures unless told to skip it.


def test_pipelines_refuse_a_corrupt_run_unless_told_to_skip_it(tiny, fresh, caplog, capsys):
    from pipelines.__main__ import main as pipelines_main
    from pipelines.base.load import MissingData, load

    _, ids, clean = tiny
    root = fresh()
    assert load(root, "set2").n_runs == 2
    f = store.run_path(root, "trajectories", "set2", ids[0])
    _flip(f, 8 * (f.stat().st_size // 2))
    with pytest.raises(MissingData, match=f"1 corrupt run.*{ids[0]} \\(trajectories file {f}: SHA-256.*--skip-corrupt"):
        load(root, "set2")
    assert pipelines_main(["--store", str(root), "--out", str(root.parent / "out"), "--experiments", "set2"]) == 2
    assert f"{ids[0]} (trajectories file {f}" in capsys.readouterr().err and not (root.parent / "out").exists()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="pipelines.base.load"):
        exp = load(root, "set2", skip_corrupt=True)
    assert f"{ids[0]} (trajectories file {f}" in caplog.text
    assert exp.seeds == [1] and set(exp.trajectories.run_id) == {ids[1]}
    pd.testing.assert_frame_equal(_sorted(exp.robots.assign(experiment="set2"), "robots")[clean["robots"].columns],
                                  without(clean, ids[0])["robots"], check_dtype=False)
