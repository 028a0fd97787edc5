"""The store's tables across schema versions: the nest table, the OPTIONAL columns, older batches.

Runs here are built by hand (``synthetic``: seeded values of every column of the schemas, a config
whose hash is the run id), so each test writes exactly the batches it needs through
``store.write_batch``. The claims checked:

* a batch written before the nest table (schema version 3, made by ``as_v3`` from a batch of this
  code: no nest file, no ``*_nest`` columns) is complete, verifies clean, reads its other tables as
  before and no nest rows (without a warning), and compacts, into batches without nest;
* the OPTIONAL threshold columns are in a batch's files only when its runs supply them: a file
  without them has the columns and the bytes it had before they existed; they round-trip value for
  value, read as nulls for other runs, and compact merges files with and without them;
* the nest file of a batch is checked like every data file: damaged or gone, its batch's runs are
  left out of every table, and ``verify --repair`` moves the whole batch.
"""
from __future__ import annotations

import hashlib
import json
import logging

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from forage import store
from forage.store import writing

ROWS = {"robots": 3, "events": 5, "trajectories": 6, "objects": 4, "nest": 3}
SORT = {"runs": ["run_id"], "robots": ["run_id", "robot"], "events": ["run_id", "seq"],
        "trajectories": ["run_id", "step", "robot"], "objects": ["run_id", "step", "object", "kind"],
        "nest": ["run_id", "step"]}
# The columns of the files of schema version 3 (before the OPTIONAL columns), as that code wrote them.
V3_COLUMNS = {
    "robots": ["run_id", "algorithm", "seed", "robot", "capability_1", "capability_2", "p1_initial", "p1_final",
               "pobj1_initial", "pobj1_final", "pobj2_initial", "pobj2_final", "trips", "successes", "failures"],
    "events": ["run_id", "seed", "robot", "seq", "step", "t", "kind", "object_type", "object", "p1", "pobj1", "pobj2",
               "x", "y"],
    "trajectories": ["run_id", "seed", "robot", "step", "t", "x", "y", "phase", "carrying", "p1", "pobj1", "pobj2"],
}
STORAGE = list(store.STORAGE_COLUMNS)
# The OPTIONAL columns of swarm.schedule (docs/model.md sec. 7), which a threshold run without one lacks.
SCHEDULE_COLUMNS = ("joined_s", "failed_s")


def synthetic(experiment: str, seed: int, threshold: bool = False) -> store.Run:
    """A run of seeded values in every column of SCHEMAS (the OPTIONAL ones with ``threshold``),
    its run id the hash of its config, as runs.execute makes it."""
    rng = np.random.default_rng([seed, threshold])
    algorithm = "threshold" if threshold else "original"
    config = json.dumps({"algorithm": {"name": algorithm}, "experiment_seed": [experiment, seed]}, sort_keys=True)
    rid = hashlib.sha256(json.dumps(json.loads(config), sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]
    tables = {}
    for t, n in ROWS.items():
        cols = {}
        for f in store.SCHEMAS[t]:
            if f.name in store.OPTIONAL.get(t, ()) and not threshold:
                continue
            if f.name == "run_id":
                cols[f.name] = [rid] * n
            elif f.name == "seed":
                cols[f.name] = np.full(n, seed)
            elif f.name in ("robot", "seq", "step", "object"):
                cols[f.name] = np.arange(n)
            elif f.name == "algorithm":
                cols[f.name] = [algorithm] * n
            elif pa.types.is_string(f.type):
                cols[f.name] = [f"{f.name}-{k}" for k in rng.integers(0, 3, n)]
            elif pa.types.is_integer(f.type):
                cols[f.name] = rng.integers(0, 50, n)
            else:
                cols[f.name] = rng.random(n)
        tables[t] = cols
    row = {"run_id": rid, "algorithm": algorithm, "seed": seed, "config": config, "config_hash": rid,
           "schema_version": store.SCHEMA_VERSION, "forage_version": "test", "created_at": "2026-01-01T00:00:00+00:00",
           "wall_s": float(rng.random()), "n_steps": 10, "dt": 0.1, "delivered_1": int(rng.integers(9)),
           "delivered_2": int(rng.integers(9)), "n_robots": ROWS["robots"], "git_revision": "unknown",
           "git_dirty": False, "versions": "{}", "command": "python -m forage", **{f"rows_{t}": n for t, n in ROWS.items()}}
    assert set(row) == set(store.SCHEMAS["runs"].names)
    tables["runs"] = {k: [v] for k, v in row.items()}
    return store.Run(experiment, rid, tables, {"forage_version": "test", "command": "python -m forage"})


def as_v3(root, experiment: str, batch: str) -> None:
    """Rewrite a batch as schema version 3 wrote it: no nest file, no rows_nest, file_nest or
    sha256_nest columns, schema_version 3 in its rows and every file's metadata (its files'
    hashes recorded again)."""
    shas = {}
    for t in ("robots", "events", "trajectories", "objects"):
        f = store.batch_path(root, t, experiment, batch)
        tbl = pq.read_table(f)
        assert not set(store.OPTIONAL.get(t, ())) & set(tbl.schema.names), "version 3 had no OPTIONAL columns"
        meta = json.loads(tbl.schema.metadata[store.META_KEY])
        meta["schema_version"] = 3
        shas[t] = store.write_atomic(tbl.replace_schema_metadata({store.META_KEY: json.dumps(meta, sort_keys=True).encode()}), f)
    store.batch_path(root, "nest", experiment, batch).unlink()
    f = store.batch_path(root, "runs", experiment, batch)
    tbl = pq.read_table(f)
    meta = json.loads(tbl.schema.metadata[store.META_KEY])
    meta["schema_version"] = 3
    tbl = tbl.drop_columns(["rows_nest", "file_nest", "sha256_nest"])
    tbl = tbl.set_column(tbl.schema.get_field_index("schema_version"), "schema_version", pa.array([3] * len(tbl), pa.int64()))
    for t, sha in shas.items():
        tbl = tbl.set_column(tbl.schema.get_field_index(f"sha256_{t}"), f"sha256_{t}", pa.array([sha] * len(tbl)))
    writing.write_runs(tbl.replace_schema_metadata({store.META_KEY: json.dumps(meta, sort_keys=True).encode(),
                                                     store.SELF_HASH_KEY: b"0" * 64}), f)


def values(root, **kw) -> dict[str, pd.DataFrame]:
    """Every table through store.read (strict: nothing left out), in a canonical row order."""
    return {t: store.read(root, t, strict=True, **kw).astype({"experiment": str})
            .sort_values(["experiment"] + SORT[t], ignore_index=True) for t in store.TABLES}


def assert_same(a: dict, b: dict, drop=STORAGE) -> None:
    for t in store.TABLES:
        x, y = a[t].drop(columns=[c for c in drop if c in a[t]]), b[t].drop(columns=[c for c in drop if c in b[t]])
        pd.testing.assert_frame_equal(x, y, check_exact=True, obj=t)


def assert_clean(root, keys: list) -> None:
    rep = store.verify(root)
    assert rep["complete"] == sorted(keys)
    assert {k: v for k, v in rep.items() if k != "complete" and v} == {}


def written(runs: list, table: str) -> pd.DataFrame:
    """The rows of ``table`` the runs were built with, as a reader gets them (nulls for the OPTIONAL
    columns a run does not have)."""
    parts = []
    for r in runs:
        df = pd.DataFrame({c: pd.Series(v) for c, v in r.tables[table].items()}).assign(experiment=r.experiment)
        parts.append(df)
    df = pd.concat(parts, ignore_index=True)
    for f in store.STORED[table]:
        if f.name not in df:
            df[f.name] = np.nan
    return df[[*store.STORED[table].names, "experiment"]].sort_values(["experiment"] + SORT[table], ignore_index=True)


# ---------------------------------------------------------------------------------------------
# Batches written before the nest table.


@pytest.fixture
def mixed_versions(tmp_path):
    """set2: a batch of version 3 (2 runs), a batch of version 4 (2 runs), a v3 batch of 1 run and a
    v4 batch of 1 run; the runs and the v3 batches' names."""
    root = tmp_path / "store"
    runs = [[synthetic("set2", s) for s in (0, 1)], [synthetic("set2", s) for s in (2, 3)],
            [synthetic("set2", 4)], [synthetic("set2", 5)]]
    names = [store.write_batch(root, rs) for rs in runs]
    for n in (names[0], names[2]):
        as_v3(root, "set2", n)
    return root, runs, names


def test_a_batch_written_before_the_nest_table_is_complete_and_reads_no_nest_rows(mixed_versions, caplog):
    root, runs, names = mixed_versions
    v3 = [r for i in (0, 2) for r in runs[i]]
    v4 = [r for i in (1, 3) for r in runs[i]]
    keys = [f"set2/{r.run_id}" for r in v3 + v4]
    assert [f.stem for f in store.files(root, "nest", "set2")] == sorted([names[1], names[3]])
    assert_clean(root, keys)
    assert store.status(root) == {("set2", r.run_id): "complete" for r in sorted(v3 + v4, key=lambda r: r.run_id)}
    assert all(store.run_problems(root, "set2", r.run_id) == [] for r in v3)
    with caplog.at_level(logging.INFO, logger="forage.store"):
        got = values(root)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert "3 run(s) of 2 batch(es) written before the nest table hold no rows of it" in caplog.text
    for t in ("robots", "events", "trajectories", "objects"):
        pd.testing.assert_frame_equal(got[t], written(v3 + v4, t), check_dtype=False, obj=t)
    pd.testing.assert_frame_equal(got["nest"], written(v4, "nest"), check_dtype=False, obj="nest")
    runs_df = got["runs"].set_index("run_id")
    assert runs_df.loc[[r.run_id for r in v3], ["rows_nest", "file_nest", "sha256_nest"]].isna().all().all()
    assert (runs_df.loc[[r.run_id for r in v3], "schema_version"] == 3).all()
    # Filters and columns work the same on a store of both versions.
    rid = v3[0].run_id
    assert store.read(root, "nest", filters=[("run_id", "==", rid)]).empty
    assert list(store.read(root, "robots", filters=[("run_id", "==", rid)], columns=["robot"]).robot) == [0, 1, 2]
    res = store.upgrade(root)   # every hash is recorded: nothing to upgrade, nothing refused
    assert res["upgraded"] == res["refused"] == [] and sorted(res["already"]) == sorted(keys)


def test_a_store_of_both_versions_compacts_into_batches_of_each(mixed_versions):
    root, runs, _ = mixed_versions
    clean = values(root)
    res = store.compact(root)
    assert (res["runs"], res["batches_before"], res["batches_after"]) == (6, 4, 2)
    assert (res["files_before"], res["files_after"]) == (2 * 5 + 2 * 6, 5 + 6)
    assert_same(values(root), clean)
    assert [len(store.files(root, t, "set2")) for t in store.TABLES] == [2, 2, 2, 2, 2, 1]
    rows = pd.read_parquet(root / "runs")
    v3 = {r.run_id for i in (0, 2) for r in runs[i]}
    assert rows.file_nest.isna().tolist() == [rid in v3 for rid in rows.run_id]
    assert_clean(root, [f"set2/{rid}" for rid in rows.run_id])
    before = {f: f.stat().st_mtime_ns for f in root.rglob("*.parquet")}
    assert store.compact(root)["runs"] == 0   # a second compact leaves the two batches alone
    assert {f: f.stat().st_mtime_ns for f in root.rglob("*.parquet")} == before


def test_a_batch_of_the_per_run_layout_holds_the_first_four_tables(tmp_path):
    """A batch whose runs rows name no files (schema version 2 and older) holds the four tables
    forage wrote then; its nest-less run is complete (checked with the hashes it records)."""
    root = tmp_path / "store"
    run = synthetic("set2", 0)
    name = store.write_batch(root, [run], name=run.run_id)
    as_v3(root, "set2", name)
    f = store.batch_path(root, "runs", "set2", name)
    tbl = pq.read_table(f)
    meta = tbl.schema.metadata[store.META_KEY]
    tbl = tbl.drop_columns([store.FILE_COLUMNS[t] for t in store.FIRST_TABLES])
    writing.write_runs(tbl.replace_schema_metadata({store.META_KEY: meta, store.SELF_HASH_KEY: b"0" * 64}), f)
    assert_clean(root, [f"set2/{run.run_id}"])
    got = values(root)
    assert got["nest"].empty and len(got["robots"]) == ROWS["robots"]
    assert store.compact(root)["runs"] == 0   # one batch: nothing to merge


# ---------------------------------------------------------------------------------------------
# The OPTIONAL columns.


def test_a_file_without_the_optional_columns_is_the_file_written_before_them(tmp_path):
    root = tmp_path / "store"
    name = store.write_batch(root, [synthetic("set2", s) for s in (0, 1)])
    for t, cols in V3_COLUMNS.items():
        f = store.batch_path(root, t, "set2", name)
        stored = pq.read_table(f)
        assert stored.schema.names == cols, t
        # The same rows written by pyarrow alone, with the file's metadata: the same bytes.
        again = tmp_path / f"{t}.parquet"
        pq.write_table(stored, again, write_page_checksum=True, row_group_size=writing.ROW_GROUP)
        assert again.read_bytes() == f.read_bytes(), t


def test_optional_columns_round_trip_and_read_as_nulls_elsewhere(tmp_path, caplog):
    root = tmp_path / "store"
    plain = [synthetic("set2", s) for s in (0, 1)]
    thresh = [synthetic("set2", s, threshold=True) for s in (0, 1, 2)]
    store.write_batch(root, plain)
    name = store.write_batch(root, thresh)
    for t, cols in store.OPTIONAL.items():
        assert pq.read_schema(store.batch_path(root, t, "set2", name)).names[-len(cols):] == list(cols)
    with caplog.at_level(logging.INFO, logger="forage.store"):
        got = values(root)
    assert caplog.text == ""
    for t in store.HASHED:
        pd.testing.assert_frame_equal(got[t], written(plain + thresh, t), check_dtype=False, obj=t)
    robots = got["robots"]
    mine = robots.run_id.isin([r.run_id for r in thresh])
    assert robots.loc[mine, ["threshold", "threshold_final"]].notna().all().all()
    assert robots.loc[~mine, ["threshold", "threshold_final"]].isna().all().all()
    assert_clean(root, [f"set2/{r.run_id}" for r in plain + thresh])
    above = store.read(root, "events", filters=[("threshold", ">", 0.5)])
    assert len(above) > 0 and above.run_id.isin([r.run_id for r in thresh]).all()

    clean = values(root)
    assert store.compact(root)["runs"] == 5
    assert_same(values(root), clean)
    [f] = store.files(root, "robots", "set2")
    assert pq.read_schema(f).names == store.STORED["robots"].names   # the union of the two batches' columns
    assert_clean(root, [f"set2/{r.run_id}" for r in plain + thresh])


def test_compact_of_batches_without_optional_columns_adds_none(tmp_path):
    root = tmp_path / "store"
    for s in range(3):
        store.write_batch(root, [synthetic("set2", s)])
    clean = values(root)
    store.compact(root)
    assert_same(values(root), clean)
    for t, cols in V3_COLUMNS.items():
        [f] = store.files(root, t, "set2")
        assert pq.read_schema(f).names == cols, t


def test_a_batch_mixing_runs_with_and_without_optional_columns_fills_nulls(tmp_path):
    root = tmp_path / "store"
    runs = [synthetic("set2", 0), synthetic("set2", 1, threshold=True)]
    name = store.write_batch(root, runs)
    assert pq.read_schema(store.batch_path(root, "robots", "set2", name)).names == store.STORED["robots"].names
    got = values(root)
    for t in store.HASHED:
        pd.testing.assert_frame_equal(got[t], written(runs, t), check_dtype=False, obj=t)
    assert got["robots"].set_index("run_id").loc[runs[0].run_id, "threshold"].isna().all()


def test_a_batch_holds_the_tables_its_runs_supply(tmp_path):
    """A writer that supplies no nest table (one that predates it) writes a batch like those of
    schema version 3, complete without it; runs of one batch must have the same tables, and
    every run the first four."""
    root = tmp_path / "store"
    older = [synthetic("set2", s) for s in (0, 1)]
    for r in older:
        del r.tables["nest"]
    name = store.write_batch(root, older)
    assert store.files(root, "nest") == [] and len(store.files(root, "robots")) == 1
    assert pd.read_parquet(root / "runs")[["rows_nest", "file_nest", "sha256_nest"]].isna().all().all()
    assert_clean(root, [f"set2/{r.run_id}" for r in older])
    assert store.read(root, "nest").empty and len(store.read(root, "robots")) == 2 * ROWS["robots"]
    store.batch_path(root, "robots", "set2", name).unlink()   # its other tables are checked as ever
    assert all(store.run_status(root, "set2", r.run_id) == "incomplete" for r in older)

    other = tmp_path / "other"
    mixed = [synthetic("set2", 2), older[0]]
    with pytest.raises(store.StoreError, match=f"run set2/{older[0].run_id} has the tables robots, events, "
                                               f"trajectories, objects, another run of its batch .*nest"):
        store.write_batch(other, mixed)
    run = synthetic("set2", 3)
    del run.tables["events"]
    with pytest.raises(store.StoreError, match=f"run set2/{run.run_id}: no events table"):
        store.write_batch(other, [synthetic("set2", 4), run])
    assert not list(other.rglob("*.parquet"))   # refused before anything is written


# ---------------------------------------------------------------------------------------------
# The nest file is a data file like the others.


@pytest.mark.parametrize("damage", ["flip", "remove"])
def test_a_damaged_nest_file_leaves_its_batch_out_of_every_table(tmp_path, damage, caplog, capsys):
    root = tmp_path / "store"
    good = [synthetic("set2", s) for s in (0, 1)]
    bad = [synthetic("set2", s) for s in (2, 3)]
    store.write_batch(root, good)
    name = store.write_batch(root, bad)
    f = store.batch_path(root, "nest", "set2", name)
    if damage == "flip":
        data = bytearray(f.read_bytes())
        data[len(data) // 2] ^= 0x10
        f.write_bytes(bytes(data))
    else:
        f.unlink()
    kind = "corrupt" if damage == "flip" else "lost"
    rep = store.verify(root)
    assert sorted(e.split(" ")[0] for e in rep[kind]) == sorted(f"set2/{r.run_id}" for r in bad)
    assert all(str(f) in e if damage == "flip" else "nest missing" in e for e in rep[kind])
    assert all(store.run_status(root, "set2", r.run_id) == ("corrupt" if damage == "flip" else "incomplete")
               for r in bad)
    with caplog.at_level(logging.WARNING, logger="forage.store"):
        got = {t: store.read(root, t) for t in store.TABLES}
    for t, df in got.items():
        assert set(df.run_id) == {r.run_id for r in good}, t   # every table leaves out the same runs
    assert all(r.run_id in caplog.text for r in bad)
    with pytest.raises(store.StoreError, match=f"strict.*{bad[0].run_id}"):
        store.read(root, "robots", strict=True)

    assert store.main(["verify", "--repair", str(root)]) == 0
    moved = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("moved: ")]
    assert len(moved) == len(store.TABLES) - (damage == "remove")   # the whole batch, its runs file first
    assert moved[0].startswith(f"moved: {store.batch_path(root, 'runs', 'set2', name)} -> ")
    assert not [p for p in root.rglob(f"{name}.parquet") if store.QUARANTINE not in p.parts]
    assert_clean(root, [f"set2/{r.run_id}" for r in good])
    pd.testing.assert_frame_equal(values(root)["nest"], written(good, "nest"), check_dtype=False)


# ---------------------------------------------------------------------------------------------
# The same, for runs the simulator wrote.

TINY = ("timing.duration=60", "timing.search_time=10", "swarm.robots=3", "swarm.objects=[3,3]")


def test_runs_of_threshold_and_other_algorithms_in_one_experiment(compose, tmp_path):
    """Sweeps of algorithm=threshold and of the modified algorithm into one experiment: one batch
    each (a batch shares its algorithm), the threshold columns in the first only, every table read
    with them (nulls for the modified runs), compacted into one batch with the same values."""
    from forage import runs
    from forage.config import validate

    root = tmp_path / "store"
    ids = {}
    for name, overrides in (("threshold", ("+experiment=set1", "algorithm=threshold")), ("modified", ("+experiment=set2",))):
        cfgs = [compose(*overrides, *TINY, f"seed={s}", f"store.root={root}") for s in (0, 1)]
        for cfg in cfgs:
            cfg.experiment = "mix"
            validate(cfg)
        outcomes = runs.execute(cfgs)
        assert [o.status for o in outcomes] == ["done", "done"]
        ids[name] = {o.run_id for o in outcomes}
    batches = store.files(root, "runs", "mix")
    assert len(batches) == 2
    for b in batches:
        mine = set(pq.read_table(b).column("run_id").to_pylist())
        for t, cols in store.OPTIONAL.items():
            names = pq.read_schema(store.batch_path(root, t, "mix", b.stem)).names
            threshold = [c for c in store.STORED[t].names if c not in SCHEDULE_COLUMNS]
            assert names == (threshold if mine == ids["threshold"] else V3_COLUMNS[t]), (t, mine)
    clean = values(root)
    for t, cols in store.OPTIONAL.items():
        cols = [c for c in cols if c not in SCHEDULE_COLUMNS]
        df = clean[t]
        th = df.run_id.isin(ids["threshold"])
        assert th.any() and (~th).any(), t
        assert df.loc[th, list(cols)].notna().all().all() and df.loc[~th, list(cols)].isna().all().all(), t
    assert set(clean["nest"].run_id) == ids["threshold"] | ids["modified"]
    assert_clean(root, [f"mix/{r}" for r in sorted(ids["threshold"] | ids["modified"])])
    assert store.compact(root)["runs"] == 4
    assert_same(values(root), clean)
    [f] = store.files(root, "robots", "mix")
    assert pq.read_schema(f).names == [c for c in store.STORED["robots"].names if c not in SCHEDULE_COLUMNS]
    assert_clean(root, [f"mix/{r}" for r in sorted(ids["threshold"] | ids["modified"])])
