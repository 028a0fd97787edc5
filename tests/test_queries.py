"""The README's query guide: every Python block runs against a real store and gives the right answer.

The blocks are executed in order in one namespace, with the guide's store path replaced by a
store of real Set I and Set II runs; their results are then checked against the store's own
totals and the paper's forager rule (pipelines.classify).
"""
from __future__ import annotations

import re
import shutil

import numpy as np
import pandas as pd
import pytest

from forage import runs as forage_runs
from forage import store
from pipelines.analyses import classify

SEEDS = (0, 1, 2)


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, re.S)


@pytest.fixture(scope="module")
def namespace(compose, repo, tmp_path_factory):
    root = tmp_path_factory.mktemp("queries-store")
    cfgs = [compose(f"+experiment={e}", f"seed={s}", f"store.root={root}")  # the paper's durations
            for e in ("set1", "set2") for s in SEEDS]
    assert all(o.status == "done" for o in forage_runs.execute(cfgs))
    readme = (repo / "README.md").read_text()
    text = readme.split("\n## Query guide", 1)[1].split("\n## ", 1)[0]
    assert 'root = "outputs/store"' in text
    blocks = python_blocks(text.replace('"outputs/store"', repr(str(root))))
    assert len(blocks) == 4
    ns: dict = {}
    for i, block in enumerate(blocks):
        exec(compile(block, f"README query guide block {i + 1}", "exec"), ns)
    ns["_root"] = root
    return ns


def test_foragers_per_run_follow_the_papers_rule(namespace):
    robots = store.read(namespace["_root"], "robots", filters=[("experiment", "==", "set2")])
    expected = classify.forager_counts(robots).set_index("seed")["foragers"]
    got = namespace["foragers_per_run"]
    assert list(got.index) == list(SEEDS)
    np.testing.assert_array_equal(got.to_numpy(), expected.loc[list(SEEDS)].to_numpy())
    assert len(namespace["final_p1"]) == len(SEEDS) * 15


def test_deliveries_over_time_add_up_to_the_run_totals(namespace):
    runs = store.read(namespace["_root"], "runs", filters=[("experiment", "==", "set2")])
    cum = namespace["cumulative"]
    assert (np.diff(cum.to_numpy(), axis=0) >= 0).all()
    np.testing.assert_allclose(cum.iloc[-1].to_numpy(), runs[["delivered_1", "delivered_2"]].mean().to_numpy())
    assert cum.iloc[-1].sum() > 0


def test_success_rate_table_covers_every_robot_with_a_trip(namespace):
    robots = store.read(namespace["_root"], "robots", filters=[("experiment", "==", "set1")])
    table = namespace["by_capability"]
    assert table["robots"].sum() == int((robots["successes"] + robots["failures"] > 0).sum())
    assert ((table["success_rate"] >= 0) & (table["success_rate"] <= 1)).all()
    assert set(table.index) <= {0.0, 0.25, 0.5, 0.75, 1.0}


def test_pickup_rates_track_capability(namespace):
    check = namespace["check"]
    assert check["size"].sum() == len(namespace["attempts"]) > 0
    enough = namespace["enough"]
    assert len(enough) >= 10
    rho = enough[["mean", "capability"]].corr(method="spearman").iloc[0, 1]
    assert rho > 0.5, f"attempt success rate does not follow capability (Spearman {rho:.2f})"


# ---------------------------------------------------------------------------------------------
# The DuckDB half of the guide: each SQL block gives the same answer as its pandas block.


def sql_blocks(text: str) -> list[str]:
    return re.findall(r"```sql\n(.*?)```", text, re.S)


@pytest.fixture(scope="module")
def sql(namespace, repo):
    import duckdb  # the optional 'duckdb' extra; make install includes it, so a missing one fails here

    readme = (repo / "README.md").read_text()
    text = readme.split("\n## Query guide", 1)[1].split("\n## ", 1)[0]
    blocks = sql_blocks(text.replace("'outputs/store/", f"'{namespace['_root']}/"))
    assert len(blocks) == 5
    con = duckdb.connect()
    return [con.sql(b).df() for b in blocks]


def test_sql_foragers_per_run_equal_pandas(namespace, sql):
    got = sql[0].set_index("seed")["foragers"]
    want = namespace["foragers_per_run"]
    assert list(got.index) == list(want.index)
    np.testing.assert_array_equal(got.to_numpy(), want.to_numpy())


def test_sql_deliveries_over_time_equal_pandas(namespace, sql):
    got = sql[1].set_index("minute")
    want = namespace["cumulative"]
    assert list(got.index) == list(want.index)
    np.testing.assert_allclose(got[["cumulative_1", "cumulative_2"]].to_numpy(), want[["type_1", "type_2"]].to_numpy())
    np.testing.assert_allclose(got[["type_1", "type_2"]].to_numpy(), namespace["per_minute"][["type_1", "type_2"]].to_numpy())


def test_sql_success_rate_table_equals_pandas(namespace, sql):
    got = sql[2].set_index("capability_from")
    want = namespace["by_capability"]
    np.testing.assert_allclose(got.index.to_numpy(), want.index.to_numpy())
    np.testing.assert_array_equal(got["robots"].to_numpy(), want["robots"].to_numpy())
    np.testing.assert_allclose(got[["success_rate", "p1_final"]].to_numpy(), want[["success_rate", "p1_final"]].to_numpy())


def test_sql_pickup_rates_equal_pandas(namespace, sql):
    got = sql[3].iloc[0]
    enough = namespace["enough"]
    assert int(got["robot_types"]) == len(enough)
    np.testing.assert_allclose(got["mean_abs_gap"], (enough["mean"] - enough["capability"]).abs().mean())
    np.testing.assert_allclose(got["pearson"], enough[["mean", "capability"]].corr().iloc[0, 1])


def test_sql_of_a_run_stored_twice_reads_it_once(namespace, repo, tmp_path):
    import duckdb

    root = tmp_path / "store"
    shutil.copytree(namespace["_root"], root)
    rid = store.read(root, "runs", filters=[("experiment", "==", "set2"), ("seed", "==", 0)])["run_id"][0]
    tables = {}
    for t in store.TABLES:
        df = store.read(root, t, filters=[("run_id", "==", rid)])
        tables[t] = {c: df[c].to_numpy() if df[c].dtype.kind in "fiub" else df[c].tolist() for c in store.SCHEMAS[t].names
                     if c not in store.OPTIONAL.get(t, ())}   # runs of no algorithm=threshold: none of them
    store.write_run(root, "set2", rid, tables, {"command": "a second sweep"})   # a second copy, in its own batch
    want = store.read(root, "robots", filters=[("experiment", "==", "set2")]).sort_values(["seed", "robot"])
    plain = pd.read_parquet(root / "robots", filters=[("experiment", "==", "set2")])
    assert len(plain) == len(want) + (want.run_id == rid).sum()       # the folder read sees it twice
    text = (repo / "README.md").read_text().split("\n## Query guide", 1)[1]
    block = sql_blocks(text.replace("'outputs/store/", f"'{root}/"))[4]
    got = duckdb.connect().sql(block).df()
    assert len(got) == len(want)
    cols = [c for c in store.SCHEMAS["robots"].names if c not in store.OPTIONAL["robots"]]
    pd.testing.assert_frame_equal(got[cols].reset_index(drop=True), want[cols].reset_index(drop=True),
                                  check_dtype=False)
