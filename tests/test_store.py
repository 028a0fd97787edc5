"""The results store as users query it (issue 2, section 5): layout, columns, run_id, determinism."""
from __future__ import annotations

import ast
import importlib
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from forage import runs, store
from forage.config import config_hash, from_dict
from conftest import STORE_RUNS, store_configs

# The column names issues 2, 3 and 19 promise (the store may add more). ``experiment`` comes from
# the partition folder.
REQUIRED = {
    "runs": ["run_id", "experiment", "algorithm", "seed", "config", "schema_version", "forage_version",
             "created_at", "wall_s", "n_steps", "delivered_1", "delivered_2"],
    "robots": ["run_id", "experiment", "algorithm", "seed", "robot", "capability_1", "capability_2",
               "p1_initial", "p1_final", "pobj1_initial", "pobj1_final", "pobj2_initial", "pobj2_final",
               "trips", "successes", "failures"],
    "events": ["run_id", "experiment", "seed", "robot", "seq", "step", "t", "kind", "object_type",
               "p1", "pobj1", "pobj2"],
    "trajectories": ["run_id", "experiment", "seed", "robot", "step", "t", "x", "y", "phase", "carrying",
                     "p1", "pobj1", "pobj2"],
    "nest": ["run_id", "experiment", "seed", "step", "t", "energy", "robots_out", "on_floor"],   # issue 19
}
# Columns that legitimately differ between two executions of the same config.
VOLATILE = {"created_at", "wall_s", "git_revision", "git_dirty", "versions", "command", "forage_version"} | set(store.STORAGE_COLUMNS)
# Row order of each table for comparisons.
KEYS = {"runs": ["run_id"], "robots": ["run_id", "robot"], "events": ["run_id", "seq"],
        "trajectories": ["run_id", "step", "robot"], "objects": ["run_id", "step", "object", "kind"], "nest": ["run_id", "step"]}


@pytest.fixture(scope="module")
def root(shared_store):
    shared_store.require(*STORE_RUNS)
    return shared_store.root


@pytest.mark.parametrize("table", list(REQUIRED))
def test_tables_have_the_promised_columns(root, table):
    df = pd.read_parquet(f"{root}/{table}")
    missing = [c for c in REQUIRED[table] if c not in df.columns]
    assert not missing, f"{table} lacks {missing}"
    assert len(df) > 0


def test_layout_is_one_file_per_table_per_batch(root):
    """Each experiment of STORE_RUNS was written by one runs.execute of two seeds: one batch, so
    one file per table, named like its runs file; the runs rows name the files that hold them."""
    runs_df = pd.read_parquet(f"{root}/runs")
    batches = sorted((f.parent.name.removeprefix("experiment="), f.stem) for f in (root / "runs").glob("experiment=*/*.parquet"))
    assert len(batches) == len(STORE_RUNS) < len(runs_df)
    for table in store.HASHED:
        files = sorted((root / table).glob("experiment=*/*.parquet"))
        assert sorted((f.parent.name.removeprefix("experiment="), f.stem) for f in files) == batches, table
        named = {(str(e), rel) for e, rel in zip(runs_df.experiment, runs_df[f"file_{table}"])}
        assert named == {(f.parent.name.removeprefix("experiment="), f.relative_to(root).as_posix()) for f in files}
        for f in files:  # rows sorted by run id, every row group with run_id statistics
            md = pq.read_metadata(f)
            ids = pq.read_table(f, columns=["run_id"]).column("run_id").to_pylist()
            assert ids == sorted(ids)
            i = md.schema.names.index("run_id")
            assert all(md.row_group(g).column(i).statistics.has_min_max for g in range(md.num_row_groups))


@pytest.mark.parametrize("table", list(REQUIRED))
def test_pandas_reads_every_run(root, table):
    runs_df = pd.read_parquet(f"{root}/runs")
    df = pd.read_parquet(f"{root}/{table}")
    assert set(df.run_id) == set(runs_df.run_id)
    assert len(runs_df) == sum(len(seeds) for _, seeds in STORE_RUNS.values())
    assert set(df.experiment.astype(str)) == set(STORE_RUNS)
    if table == "robots":
        assert len(df) == 15 * len(runs_df)


@pytest.mark.parametrize("reader", ["pandas", "store.read"])
def test_filter_on_experiment(root, reader):
    flt = [("experiment", "==", "set1")]
    if reader == "pandas":
        df = pd.read_parquet(f"{root}/robots", filters=flt)
    else:
        df = store.read(root, "robots", filters=flt)
    everything = pd.read_parquet(f"{root}/robots")
    assert set(df.experiment.astype(str)) == {"set1"}
    assert len(df) == (everything.experiment.astype(str) == "set1").sum() == 15 * len(STORE_RUNS["set1"][1])
    assert set(df.algorithm) == {"original"}


FILTER_FORMS = {
    "in, one value": ([("kind", "in", "arrive")], lambda d: d.kind == "arrive"),
    "not in": ([("kind", "not in", ["leave", "arrive"])], lambda d: ~d.kind.isin(["leave", "arrive"])),
    "= and <": ([("seed", "=", 1), ("robot", "<", 3)], lambda d: (d.seed == 1) & (d.robot < 3)),
    "or (DNF)": ([[("robot", "==", 0)], [("robot", ">=", 14), ("kind", "!=", "leave")]],
                 lambda d: (d.robot == 0) | ((d.robot >= 14) & (d.kind != "leave"))),
    "experiment in a tuple": ([("experiment", "in", ("set1", "narrow")), ("t", ">", 100.0)],
                              lambda d: d.experiment.isin(["set1", "narrow"]) & (d.t > 100)),
    "run_id !=": ([("run_id", "!=", "?"), ("object_type", "<=", 1)], lambda d: d.object_type <= 1),
}


@pytest.mark.parametrize("form", list(FILTER_FORMS))
def test_read_filter_forms_match_pandas(root, form):
    filters, mask = FILTER_FORMS[form]
    everything = store.read(root, "events")
    got = store.read(root, "events", filters=filters).sort_values(["run_id", "seq"], ignore_index=True)
    want = everything[mask(everything)].sort_values(["run_id", "seq"], ignore_index=True)
    assert 0 < len(got) < len(everything)
    pd.testing.assert_frame_equal(got.astype({"experiment": str}), want.astype({"experiment": str}))


@pytest.mark.parametrize("filters,message", [
    ([("kind", "~=", "arrive")], "unknown operator; valid: ==, =, !=, <, <=, >, >=, in, not in"),
    ([("kynd", "==", "arrive")], "unknown column"),
    ([("kind", "==")], r"expected \(column, op, value\)"),
])
def test_bad_filters_are_one_line_errors(root, filters, message):
    with pytest.raises(store.StoreError, match=message) as err:
        store.read(root, "events", filters=filters)
    assert "\n" not in str(err.value)


def test_store_read_matches_pandas(root):
    for table in REQUIRED:
        a = store.read(root, table).sort_values(KEYS[table], ignore_index=True)
        b = pd.read_parquet(f"{root}/{table}").sort_values(KEYS[table], ignore_index=True)
        assert len(a) == len(b) > 0
        for col in REQUIRED[table]:
            pd.testing.assert_series_equal(a[col].astype(object) if col == "experiment" else a[col],
                                           b[col].astype(str).astype(object) if col == "experiment" else b[col],
                                           check_dtype=False, obj=f"{table}.{col}")


def test_pobj_columns_null_for_original_filled_for_modified(root):
    runs_df = pd.read_parquet(f"{root}/runs")
    original = set(runs_df.run_id[runs_df.algorithm == "original"])
    assert original and len(original) < len(runs_df)
    for table, cols in (("robots", ["pobj1_initial", "pobj1_final", "pobj2_initial", "pobj2_final"]),
                        ("events", ["pobj1", "pobj2"]), ("trajectories", ["pobj1", "pobj2"])):
        df = pd.read_parquet(f"{root}/{table}")
        orig = df.run_id.isin(original)
        assert df.loc[orig, cols].isna().all().all(), table
        assert df.loc[~orig, cols].notna().all().all(), table


def test_trajectories_are_sampled_every_record_interval(root):
    runs_df = pd.read_parquet(f"{root}/runs")
    tr = pd.read_parquet(f"{root}/trajectories")
    assert set(tr.phase) <= {"resting", "searching", "returning"} and set(tr.phase) >= {"resting", "searching"}
    assert set(tr.carrying) == {0, 1, 2}
    assert not ((tr.carrying > 0) & (tr.phase != "returning")).any()  # only returning robots carry
    for _, run in runs_df.iterrows():
        cfg = json.loads(run.config)
        mine = tr[tr.run_id == run.run_id]
        every, duration = cfg["record"]["every"], cfg["timing"]["duration"]
        ts = np.sort(mine.t.unique())
        np.testing.assert_allclose(ts, np.arange(0, duration + every / 2, every))
        assert len(mine) == len(ts) * cfg["swarm"]["robots"]
        assert (mine.groupby("t").robot.nunique() == cfg["swarm"]["robots"]).all()


def test_runs_table_agrees_with_events(root):
    runs_df = pd.read_parquet(f"{root}/runs")
    ev = pd.read_parquet(f"{root}/events")
    deliver = ev[(ev.kind == "arrive") & (ev.object_type > 0)]
    for _, run in runs_df.iterrows():
        cfg = json.loads(run.config)
        mine = deliver[deliver.run_id == run.run_id]
        assert run.delivered_1 == (mine.object_type == 1).sum()
        assert run.delivered_2 == (mine.object_type == 2).sum()
        assert run.n_steps == round(cfg["timing"]["duration"] / cfg["timing"]["dt"])
        assert run.schema_version == store.SCHEMA_VERSION
        assert run.algorithm == cfg["algorithm"]["name"]


# ---------------------------------------------------------------------------------------------
# run_id: a short content hash of the resolved model config including the seed.


def test_run_id_is_the_hash_of_the_stored_config(root):
    runs_df = pd.read_parquet(f"{root}/runs")
    for _, run in runs_df.iterrows():
        assert re.fullmatch(r"[0-9a-f]{8,16}", run.run_id)
        cfg = json.loads(run.config)
        assert cfg["seed"] == run.seed
        assert "store" not in cfg  # where results are written does not change them
        assert config_hash(from_dict(dict(cfg, store={"root": "/elsewhere"}))) == run.run_id


def test_run_id_is_stable_and_content_addressed(compose, tmp_path):
    a = compose("+experiment=set2", "seed=3", f"store.root={tmp_path / 'a'}")
    b = compose("+experiment=set2", "seed=3", f"store.root={tmp_path / 'b'}")
    assert config_hash(a) == config_hash(b)
    assert config_hash(a) == config_hash(compose("+experiment=set2", "seed=3"))  # run again, same id
    assert config_hash(a) != config_hash(compose("+experiment=set2", "seed=4"))
    assert config_hash(a) != config_hash(compose("+experiment=set2", "seed=3", "algorithm.pickup.update=trip"))
    assert config_hash(a) != config_hash(compose("+experiment=set1", "seed=3"))


def test_every_run_is_complete(root):
    runs_df = pd.read_parquet(f"{root}/runs")
    for _, run in runs_df.iterrows():
        assert store.run_status(root, str(run.experiment), run.run_id) == "complete"
    rep = store.verify(root)
    assert len(rep["complete"]) == len(runs_df)
    assert not any(rep[k] for k in rep if k != "complete")


# ---------------------------------------------------------------------------------------------
# Determinism: the same config and seed give the same tables, bit for bit.


def test_same_config_same_tables(root, tmp_path):
    again = tmp_path / "again"
    outcomes = runs.execute(store_configs(again, ("set1", "set2-trip"), seeds=(1,)))
    assert [o.status for o in outcomes] == ["done", "done"]
    flt = [("run_id", "in", [o.run_id for o in outcomes])]
    for table in store.TABLES:
        a = pd.read_parquet(f"{root}/{table}", filters=flt).sort_values(KEYS[table], ignore_index=True)
        b = pd.read_parquet(f"{again}/{table}").sort_values(KEYS[table], ignore_index=True)
        cols = [c for c in a.columns if c not in VOLATILE]
        assert set(a.experiment.astype(str)) == {"set1", "set2-trip"}
        pd.testing.assert_frame_equal(a[cols].astype({"experiment": str}), b[cols].astype({"experiment": str}), obj=table)


def test_rerun_skips_complete_runs(root):
    before = {f: f.stat().st_mtime_ns for f in root.glob("*/experiment=set1/*.parquet")}
    outcomes = runs.execute(store_configs(root, ("set1",)))
    assert [o.status for o in outcomes] == ["skipped"] * len(STORE_RUNS["set1"][1])
    assert {f: f.stat().st_mtime_ns for f in root.glob("*/experiment=set1/*.parquet")} == before


# ---------------------------------------------------------------------------------------------
# The package's layering: each module of forage.store imports only the ones before it.

# The order of forage/store/__init__.py's docstring; a new module must be placed in it. A strict
# order in which each module imports only earlier ones leaves no room for an import cycle.
LAYERS = ("schema", "writing", "checks", "reading", "maintenance", "cli")


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """(modules of forage.store, other modules of forage or pipelines) that the source at ``path``
    imports, relative or absolute, at any depth (a function's local import counts); the package
    itself counts as ``__init__``."""
    inner, outer = set(), set()

    def add(dotted: str) -> None:
        parts = dotted.split(".")
        if parts[:2] == ["forage", "store"]:
            inner.add(parts[2] if len(parts) > 2 else "__init__")
        elif parts[0] in ("forage", "pipelines"):
            outer.add(dotted)

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                add(a.name)
        elif isinstance(node, ast.ImportFrom):
            base = ["forage", "store"][:max(0, 3 - node.level)] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            if node.module is None or module in ("forage", "forage.store"):  # from . import x: x may be a module
                for a in node.names:
                    add(f"{module}.{a.name}")
            else:
                add(module)
    return inner, outer


def test_store_modules_import_only_the_layers_below_them():
    folder = Path(store.__file__).parent
    assert sorted(p.stem for p in folder.glob("*.py")) == sorted(("__init__", "__main__") + LAYERS)
    for i, name in enumerate(LAYERS):
        importlib.import_module(f"forage.store.{name}")
        inner, outer = _imports(folder / f"{name}.py")
        above = inner - set(LAYERS[:i])
        assert not above, f"forage.store.{name} imports {sorted(above)}: only {list(LAYERS[:i])} are below it"
        # The run-id hash (forage.identity, the standard library only) is the store's one use of forage.
        assert outer <= {"forage.identity"}, f"forage.store.{name} imports {sorted(outer)}: the store stands on pyarrow alone"
    assert _imports(folder / "__main__.py") == ({"cli"}, set())
    # The package imports the writing side at once and the reading side at first use (store._LAZY).
    eager = _imports(folder / "__init__.py")[0]
    assert eager == {"schema", "writing", "checks"} and eager | set(store._LAZY.values()) == set(LAYERS)


def test_import_rejects_a_module_that_imports_one_above_it(tmp_path):
    """The check above can fail: a schema that imports reading, or a module importing the package."""
    for src in ("from .reading import read", "from . import checks", "from forage.store import cli",
                "from forage import store", "def f():\n    from .. import store"):
        (tmp_path / "m.py").write_text(src + "\n")
        inner, _ = _imports(tmp_path / "m.py")
        assert inner and not inner <= set(LAYERS[:1]), src
    (tmp_path / "m.py").write_text("from forage import trial\n")
    assert _imports(tmp_path / "m.py") == (set(), {"forage.trial"})


def test_importing_the_store_imports_neither_pipelines_nor_the_simulator_nor_the_reader():
    show = "print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in ('forage', 'pipelines', 'pandas') or m == 'pyarrow.dataset')))"
    code = f"import sys, forage.store; {show}; forage.store.read; {show}"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    writer, reader = (line.split() for line in res.stdout.splitlines())
    # A simulating process writes runs and checks them; it never needs pandas or pyarrow.dataset.
    assert writer == sorted(["forage", "forage.identity", "forage.store"]
                            + [f"forage.store.{m}" for m in ("schema", "writing", "checks")])
    assert "forage.store.reading" in reader and "pandas" in reader and "pyarrow.dataset" in reader
