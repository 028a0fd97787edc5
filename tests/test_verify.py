"""The store's completeness rules, ``verify``, tolerant reading, old schemas and provenance.

A small store is written once through runs.execute (the CLI's code path); each test that damages
it works on a copy. Damage is done by hand, the way a crash, a full disk or an older forage
would leave a file: truncated, missing, edited; runs whose parts disagree (a wrong row count or
hash) are written consistently through ``store.write_run``, so that the completeness rules, not
the file hashes, are what catches them. Bit flips and the other damage of issue 12 are in
test_integrity.py.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from forage import provenance, runs, store
from forage.config import config_hash, from_dict
from test_integrity import as_legacy

SMALL = ("+experiment=set2", "timing.duration=20", "timing.search_time=5", "swarm.robots=5", "swarm.objects=[4,4]")
SEEDS = (0, 1, 2)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def built(tmp_path_factory, compose):
    root = tmp_path_factory.mktemp("verify") / "store"
    cfgs = [compose(*SMALL, f"seed={s}", f"store.root={root}") for s in SEEDS]
    runs.execute(cfgs, max_batch=1)  # one batch per run: damage to a file is damage to one run
    return root, [config_hash(c) for c in cfgs]


@pytest.fixture
def damaged(built, tmp_path):
    """A private copy of the built store: (root, run_ids)."""
    root, ids = built
    copy = tmp_path / "store"
    shutil.copytree(root, copy)
    return copy, ids


def _file(root, table, rid) -> Path:
    return store.run_path(root, table, "set2", rid)


def _rewrite(path: Path, change) -> None:
    """Rewrite a Parquet file in place with ``change(table) -> table`` (metadata kept unless
    changed): a hand edit, which the run's hashes catch."""
    tbl = pq.read_table(path)
    pq.write_table(change(tbl), path)


def _write_again(root, rid, change) -> None:
    """Write run ``rid`` again through ``store.write_run`` after ``change(tables, provenance)``:
    hashes and metadata consistent, whatever ``change`` did to the values. Its old batch (of this
    run alone) is removed first, so the new one is its only copy."""
    tables = {}
    for t in store.TABLES:
        df = store.read(root, t, filters=[("run_id", "==", rid)])
        tables[t] = {c: df[c].to_numpy() if df[c].dtype.kind in "fiub" else df[c].tolist() for c in store.SCHEMAS[t].names
                     if c not in store.OPTIONAL.get(t, ())}   # runs of no algorithm=threshold: none of them
    old = _file(root, "runs", rid)
    prov = json.loads(pq.read_metadata(old).metadata[b"forage"])
    for k in ("run_id", "experiment", "table", "schema_version", "batch", "runs"):
        prov.pop(k, None)
    change(tables, prov)
    for t in store.TABLES:
        store.batch_path(root, t, "set2", old.stem).unlink()
    store.write_run(root, "set2", rid, tables, prov)


def test_clean_store_verifies(built, capsys):
    root, ids = built
    rep = store.verify(root)
    assert sorted(rep["complete"]) == sorted(f"set2/{r}" for r in ids)
    assert rep["incomplete"] == rep["lost"] == rep["corrupt"] == rep["orphaned"] == rep["unchecked"] == []
    assert store.main(["verify", str(root)]) == 0
    assert capsys.readouterr().out.startswith(
        "3 complete, 0 incomplete, 0 lost, 0 corrupt, 0 orphaned temporary files, 0 unchecked")
    assert all(store.run_status(root, "set2", r, r) == "complete" for r in ids)


def test_truncated_file_is_corrupt_and_read_skips_its_run(damaged, caplog):
    root, ids = damaged
    f = _file(root, "events", ids[1])
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    res = subprocess.run([sys.executable, "-m", "forage.store", "verify", str(root)], capture_output=True, text=True)
    assert res.returncode == 1
    [line] = [ln for ln in res.stdout.splitlines() if ln.startswith("corrupt: ")]
    assert line.startswith(f"corrupt: set2/{ids[1]} (events file {f}: SHA-256 ") and "footer unreadable" in line
    with caplog.at_level(logging.WARNING, logger="forage.store"):
        events = store.read(root, "events")
        robots = store.read(root, "robots")
    # The rest of the dataset still reads, and every table leaves out the same run.
    assert set(events.run_id) == set(robots.run_id) == {ids[0], ids[2]}
    assert str(f) in caplog.text
    assert len(store.read(root, "robots", complete_only=False).run_id.unique()) == 3
    assert set(store.read(root, "events", complete_only=False).run_id) == {ids[0], ids[2]}
    assert store.run_status(root, "set2", ids[1]) == "corrupt"


def test_damaged_data_pages_are_left_out_naming_the_file(damaged, caplog):
    root, ids = damaged
    f = _file(root, "events", ids[0])
    b = bytearray(f.read_bytes())
    for i in range(8, 300):  # page headers and data; the footer stays intact
        b[i] ^= 0xFF
    f.write_bytes(bytes(b))
    with caplog.at_level(logging.WARNING, logger="forage.store"):
        events = store.read(root, "events")
    assert set(events.run_id) == {ids[1], ids[2]} and str(f) in caplog.text
    with pytest.raises(store.StoreError, match=f"strict read.*{f}"):
        store.read(root, "events", strict=True)
    [entry] = store.verify(root)["corrupt"]
    assert entry.startswith(f"set2/{ids[0]} (events file {f}: SHA-256 ") and "pages fail to decode" in entry


def _short(tables, prov):
    tables["robots"] = {k: v[:4] for k, v in tables["robots"].items()}


def _runs_value(col, val):
    def change(tables, prov):
        tables["runs"][col] = [val]
    return change


@pytest.mark.parametrize("damage,reason,category", [
    ("missing", "trajectories missing", "lost"),
    ("no-runs", "no runs file", "incomplete"),
    ("short", "robots has 4 rows, runs says 5", "incomplete"),
    ("hash", "config hash 000000000000 !=", "incomplete"),
    ("newer", "schema_version 99 is newer", "incomplete"),
    ("edited", "robots file", "corrupt"),
])
def test_incomplete_runs(damaged, damage, reason, category, caplog):
    root, ids = damaged
    rid = ids[2]
    if damage == "missing":
        _file(root, "trajectories", rid).unlink()
    elif damage == "no-runs":
        _file(root, "runs", rid).unlink()
    elif damage == "short":
        _write_again(root, rid, _short)
    elif damage == "hash":
        _write_again(root, rid, _runs_value("config_hash", "0" * 12))
    elif damage == "newer":
        _write_again(root, rid, _runs_value("schema_version", 99))
    elif damage == "edited":  # by hand: the row count problem is found, and the hash mismatch
        _rewrite(_file(root, "robots", rid), lambda t: t.slice(0, 4))
    problems = store.run_problems(root, "set2", rid)
    assert any(reason in p for p in problems), problems
    assert store.run_status(root, "set2", rid) == ("corrupt" if category == "corrupt" else "incomplete")
    rep = store.verify(root)
    assert len(rep[category]) == 1 and rep[category][0].startswith(f"set2/{rid} (") and reason in rep[category][0]
    if damage == "edited":
        assert "SHA-256" in rep["corrupt"][0] and "robots has 4 rows, runs says 5" in rep["corrupt"][0]
    assert len(rep["complete"]) == 2
    assert store.main(["verify", str(root)]) == 1
    with caplog.at_level(logging.WARNING, logger="forage.store"):
        assert rid not in set(store.read(root, "runs").run_id)
        assert rid not in set(store.read(root, "events").run_id)
    assert f"set2/{rid}" in caplog.text
    assert store.run_status(root, "set2", "0123456789ab") == "missing"


def test_stored_config_must_hash_to_the_run_id(damaged):
    root, ids = damaged

    def tamper(tables, prov):
        cfg = json.loads(tables["runs"]["config"][0])
        cfg["swarm"]["robots"] = 6
        tables["runs"]["config"] = [json.dumps(cfg, sort_keys=True)]

    _write_again(root, ids[0], tamper)
    assert f"set2/{ids[0]} (stored config does not hash to the run id)" in store.verify(root)["incomplete"]
    # The same edit by hand breaks the runs file's own SHA-256.
    i = store.STORED["runs"].get_field_index("seed")
    _rewrite(_file(root, "runs", ids[1]), lambda t: t.set_column(i, "seed", pa.array([7], pa.int64())))
    [entry] = store.verify(root)["corrupt"]
    assert entry.startswith(f"set2/{ids[1]} (runs file {_file(root, 'runs', ids[1])}: SHA-256 ")
    assert "differs from the one in its footer" in entry


def test_orphans_are_only_temporaries_of_gone_writers(damaged):
    root, ids = damaged
    folder = _file(root, "events", ids[0]).parent
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    host = store.HOST
    names = {
        "dead": f".{ids[0]}.parquet.{host}.{dead_pid}.0123abcd.tmp",
        "alive": f".{ids[0]}.parquet.{host}.{os.getpid()}.0123abcd.tmp",
        "other-host-old": f".{ids[0]}.parquet.elsewhere.1.0123abcd.tmp",
        "other-host-new": f".{ids[1]}.parquet.elsewhere.1.0123abcd.tmp",
    }
    for n in names.values():
        (folder / n).write_bytes(b"PAR1 half a file")
    old = time.time() - 2 * store.STALE_AFTER
    os.utime(folder / names["other-host-old"], (old, old))
    orphaned = {Path(p).name for p in store.verify(root)["orphaned"]}
    assert orphaned == {names["dead"], names["other-host-old"]}
    assert store.main(["verify", str(root)]) == 1
    assert store.main(["clean", str(root)]) == 0
    assert sorted(p.name for p in folder.glob(".*.tmp")) == sorted([names["alive"], names["other-host-new"]])
    assert store.main(["verify", str(root)]) == 0  # temporaries of live writers are not problems
    # Readers never see temporaries.
    assert set(store.read(root, "events").run_id) == set(ids)


def test_file_of_an_older_schema_reads_missing_columns_as_nulls(damaged):
    root, ids = damaged
    as_legacy(root, "set2", ids[0])  # forage wrote narrower files before it recorded hashes
    _rewrite(_file(root, "robots", ids[0]), lambda t: t.drop_columns(["pobj2_final", "failures"]))
    df = store.read(root, "robots")
    assert {"pobj2_final", "failures"} <= set(df.columns)
    old = df[df.run_id == ids[0]]
    new = df[df.run_id != ids[0]]
    assert old.pobj2_final.isna().all() and old.failures.isna().all()
    assert new.pobj2_final.notna().all() and new.failures.notna().all()
    assert len(old) == 5 and len(new) == 10
    runs_df = store.read(root, "runs")
    assert runs_df.set_index("run_id").loc[ids[0], list(store.HASH_COLUMNS.values())].isna().all()


def test_all_files_lacking_a_column_still_give_the_column(damaged):
    root, ids = damaged
    for rid in ids:
        as_legacy(root, "set2", rid)
        _rewrite(_file(root, "events", rid), lambda t: t.drop_columns(["pobj2"]))
    df = store.read(root, "events")
    assert "pobj2" in df.columns and df.pobj2.isna().all() and len(df) > 0
    assert list(df.columns) == [f.name for f in store.SCHEMAS["events"]] + ["experiment"]


def test_read_filters_and_columns(built):
    root, ids = built
    df = store.read(root, "robots", filters=[("run_id", "in", ids[:2]), ("robot", ">=", 3)], columns=["run_id", "robot"])
    assert list(df.columns) == ["run_id", "robot"]
    assert set(df.run_id) == set(ids[:2]) and set(df.robot) == {3, 4}
    assert store.read(root, "runs", filters=[("experiment", "==", "nope")]).empty
    assert store.read(root.parent / "no-store", "events").empty
    with pytest.raises(store.StoreError, match="unknown table"):
        store.read(root, "robot")


def test_provenance_in_every_file_and_in_runs(built):
    root, ids = built
    runs_df = store.read(root, "runs").set_index("run_id")
    git = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True)
    head = git.stdout.strip() if git.returncode == 0 else "unknown"
    for rid in ids:
        row = runs_df.loc[rid]
        assert config_hash(from_dict(dict(json.loads(row.config), store={"root": str(root)}))) == rid
        assert row.config_hash == rid and row.schema_version == store.SCHEMA_VERSION
        for table in store.TABLES:
            f = _file(root, table, rid)
            if table != "runs":
                assert row[store.FILE_COLUMNS[table]] == f.relative_to(root).as_posix()
            meta = json.loads(pq.read_metadata(f).metadata[b"forage"])
            assert (meta["batch"], meta["experiment"], meta["table"]) == (f.stem, "set2", table)
            assert meta["schema_version"] == store.SCHEMA_VERSION
            assert meta["git_revision"] == head == row.git_revision
            assert meta["git_dirty"] == bool(row.git_dirty)
            assert set(meta["versions"]) >= {"numpy", "pandas", "pyarrow", "hydra-core", "python"}
            assert meta["versions"] == json.loads(row.versions)
            assert meta["forage_version"] == row.forage_version != "unknown"
            # A batch file holds many runs: their configs are in the runs rows, not in its metadata.
            assert "config" not in meta and "run_id" not in meta
            assert meta.get("command") == (row.command if table == "runs" else None)


def test_command_line_is_retypeable():
    line = provenance.command_line(["/x/forage/__main__.py", "--multirun", "seed=range(3)", "store.root=/a b"])
    assert line == "python -m forage --multirun 'seed=range(3)' 'store.root=/a b'"


def test_read_filters_on_runs_columns_and_config_values(built):
    """A filter on a column of runs, or on a value of the stored config, selects runs of any table."""
    root, ids = built
    runs_df = store.read(root, "runs")
    seed1 = runs_df.loc[runs_df.seed == 1, "run_id"].item()
    by_config = store.read(root, "robots", filters=[("config.seed", "==", 1)])
    assert set(by_config.run_id) == {seed1} and len(by_config) == 5
    assert set(store.read(root, "events", filters=[("config.swarm.robots", "==", 5), ("config.seed", "in", [0, 2])])
               .run_id) == set(ids) - {seed1}
    assert store.read(root, "robots", filters=[("config.swarm.robots", ">", 5)]).empty
    assert store.read(root, "robots", filters=[("config.no.such.key", ">", 5)]).empty   # missing: no match
    assert set(store.read(root, "trajectories", filters=[("n_robots", "==", 5), ("config_hash", "!=", seed1)],
                          columns=["run_id"]).run_id) == set(ids) - {seed1}
    assert list(store.read(root, "runs", filters=[("config.seed", "==", 2)]).run_id) == \
        list(runs_df.loc[runs_df.seed == 2, "run_id"])
    with pytest.raises(store.StoreError, match="config.<key>"):
        store.read(root, "robots", filters=[("no_such_column", "==", 1)])


def test_a_live_writers_leftovers_are_nothing_yet_in_every_status(tmp_path, compose, monkeypatch):
    """One rule for a writer still running (docs/reliability.md, "Status words"): the data files
    of its unfinished batch make no run incomplete (run_status, status and verify agree: the run
    is missing, nothing is orphaned); once the writer is gone they are a batch that never
    finished, and every status says incomplete."""
    root = tmp_path / "store"
    cfg = compose(*SMALL, "seed=0", f"store.root={root}")
    rid = config_hash(cfg)
    runs.execute([cfg])
    runs_file, = store.files(root, "runs")
    runs_file.unlink()   # the batch as it is before its runs file is written
    live = store.writing.new_batch_name()   # this process's, and being written now
    for t in store.HASHED:
        f, = store.files(root, t)
        f.rename(f.with_name(f"{live}.parquet"))
    monkeypatch.setattr(store.writing, "WRITING", {live})
    assert store.run_status(root, "set2", rid) == "missing"
    assert store.status(root) == {}
    assert store.scan(root).status(("set2", rid)) == "missing"
    rep = store.verify(root)
    assert rep["incomplete"] == rep["orphaned"] == [] and rep["complete"] == []
    monkeypatch.setattr(store.writing, "WRITING", set())   # the writer is gone
    assert store.run_status(root, "set2", rid) == "incomplete"
    assert store.status(root) == {("set2", rid): "incomplete"}
    rep = store.verify(root)
    assert [e.split(" ")[0] for e in rep["incomplete"]] == [f"set2/{rid}"] and len(rep["orphaned"]) == len(store.HASHED)
    assert set(store.STATUSES) == {"complete", "unchecked", "corrupt", "lost", "incomplete", "missing"}
