"""The sensitivity map (pipelines/studies/sensitivity_map.py, conf/experiment/sensitivity.yaml).

The map reads the duration axis inside longer runs, which is right only if P1 at time t of a
run equals the final P1 of the same run stopped at t: checked on real runs. The statistics are
checked on hand-made cells with known answers, the cell grouping and the forager fraction on a
small real sweep against the paper's rule in pipelines.classify.
"""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from forage import runs as forage_runs
from pipelines.analyses import classify
from pipelines.studies import sensitivity_map

SHORT = ("timing.search_time=5",)


def write_runs(compose, root, overrides_list, seeds=(0, 1)):
    """Set II runs (experiment name set2) with ``overrides_list`` x ``seeds`` into ``root``."""
    cfgs = [compose("+experiment=set2", *SHORT, *ov, f"seed={s}", f"store.root={root}")
            for ov in overrides_list for s in seeds]
    assert all(o.status == "done" for o in forage_runs.execute(cfgs))


@pytest.fixture(scope="module")
def grid_store(compose, tmp_path_factory):
    """A 2 x 2 sweep (delta x objects), 2 seeds per cell, 30 s runs sampled every second."""
    root = tmp_path_factory.mktemp("sensitivity-store")
    grid = [(f"algorithm.leave.delta={d}", f"swarm.objects={o}") for d in (0.0015, 0.006) for o in ("[10,12]", "[30,35]")]
    write_runs(compose, root, [("timing.duration=30", *g) for g in grid])
    return root


def test_p1_at_time_t_is_the_final_p1_of_a_run_stopped_at_t(compose, tmp_path):
    write_runs(compose, tmp_path / "long", [("timing.duration=30",)])
    write_runs(compose, tmp_path / "short", [("timing.duration=12",)])
    runs, robots, samples = sensitivity_map.load(tmp_path / "long", "set2")
    at = sensitivity_map.p1_at(runs, robots, samples, [12.0]).drop(columns="duration")
    s_runs, s_robots, _ = sensitivity_map.load(tmp_path / "short", "set2")
    short = s_robots.merge(s_runs[["run_id", "seed"]], on="run_id")
    long_ = at.merge(runs[["run_id", "seed"]], on="run_id")
    a = long_.sort_values(["seed", "robot"])["p1"].to_numpy()
    b = short.sort_values(["seed", "robot"])["p1_final"].to_numpy()
    assert len(a) == len(b) == 2 * 15
    np.testing.assert_array_equal(a, b)
    assert (a != 0.04).any(), "P1 never moved: the equivalence would hold trivially"


def test_cells_are_the_swept_configurations(grid_store):
    runs, robots, samples = sensitivity_map.load(grid_store, "set2")
    assert sensitivity_map.axes_of(runs) == ["algorithm.leave.delta", "swarm.objects"]
    p1 = sensitivity_map.p1_at(runs, robots, samples, None)
    assert sorted(p1["duration"].unique()) == [8.0, 15.0, 30.0]
    with pytest.raises(sensitivity_map.MissingData, match="not sampled"):
        sensitivity_map.p1_at(runs, robots, samples, [7.55])  # between two samples: nothing to read
    table, meta = sensitivity_map.summarise(runs, p1, np.random.default_rng(0))
    assert len(table) == 2 * 2 * 3 and (table["n_runs"] == 2).all() and (table["n_robots"] == 30).all()
    assert meta["axes"] == ["algorithm.leave.delta", "swarm.objects", "duration"]
    assert meta["paper"]["algorithm.leave.delta"] == 0.0015  # Set II, Table VIII
    again, _ = sensitivity_map.summarise(runs, p1, np.random.default_rng(0))
    pd.testing.assert_frame_equal(table, again)


def test_forager_fraction_is_the_papers_rule_on_final_p1(grid_store):
    runs, robots, samples = sensitivity_map.load(grid_store, "set2")
    table, _ = sensitivity_map.summarise(runs, sensitivity_map.p1_at(runs, robots, samples, [30.0]), np.random.default_rng(0))
    rb = robots.merge(runs, on="run_id")
    rb["forager"] = classify.foragers(rb)
    expected = (rb.groupby(["algorithm.leave.delta", "swarm.objects", "run_id"])["forager"].mean()
                .groupby(level=[0, 1]).mean())
    got = table.set_index(["algorithm.leave.delta", "swarm.objects"])["forager_fraction"]
    pd.testing.assert_series_equal(got.sort_index(), expected.rename("forager_fraction").sort_index(), check_names=False)
    assert (got > 0).any()


def _synthetic(cells: dict) -> tuple[pd.DataFrame, pd.DataFrame]:
    """runs and p1 tables for hand-made cells: robot.speed value -> (runs, N) final P1."""
    runs, p1 = [], []
    for speed, values in cells.items():
        for r, row in enumerate(values):
            rid = f"{speed}-{r}"
            runs.append({"run_id": rid, "seed": r, "robot.speed": speed, "algorithm.name": "original",
                         "algorithm.leave.p_min": 0.002, "algorithm.leave.p_max": 0.08,
                         "algorithm.leave.delta": 0.0003, "timing.duration": 180.0})
            p1 += [{"run_id": rid, "robot": i, "duration": 180.0, "p1": v} for i, v in enumerate(row)]
    return pd.DataFrame(runs), pd.DataFrame(p1)


def test_allocation_needs_two_modes_and_a_wide_spread():
    rng = np.random.default_rng(1)
    d = 0.0003
    lattice = lambda x: 0.04 + np.round((np.asarray(x) - 0.04) / d) * d
    split = [lattice(np.r_[rng.uniform(0.002, 0.01, 8), rng.uniform(0.072, 0.08, 7)]) for _ in range(8)]
    # Few steps from p_initial: p0, p0 - d, p0 - 3d, p0 - 6d (one, two, three failures in a row).
    narrow = [0.04 - d * rng.choice([0, 1, 3, 6], size=15, p=[0.4, 0.3, 0.2, 0.1]) for _ in range(8)]
    one_mode = [lattice(np.clip(rng.normal(0.041, 0.012, 15), 0.002, 0.08)) for _ in range(8)]
    runs, p1 = _synthetic({0.1: split, 0.2: narrow, 0.3: one_mode})
    table, meta = sensitivity_map.summarise(runs, p1, np.random.default_rng(0))
    t = table.set_index("robot.speed")
    assert t.loc[0.1, "bimodal"] and t.loc[0.1, "allocation"]
    assert t.loc[0.2, "bimodal"] and not t.loc[0.2, "allocation"], "lattice clusters near p_initial are not allocation"
    assert not t.loc[0.3, "bimodal"] and not t.loc[0.3, "allocation"]
    assert t.loc[0.1, "forager_fraction"] == pytest.approx(7 / 15)
    assert t.loc[0.2, "p1_range"] < 0.1 < 0.9 < t.loc[0.1, "p1_range"]
    assert meta["n_allocation"] == 1


def test_main_writes_both_maps_and_their_numbers(grid_store, tmp_path):
    assert sensitivity_map.main(["--store", str(grid_store), "--experiment", "set2", "--out", str(tmp_path)]) == 0
    for kind in ("dip", "foragers"):
        assert (tmp_path / f"sensitivity_{kind}_set2.png").stat().st_size > 10_000
    data = json.loads((tmp_path / "sensitivity_set2.json").read_text())
    assert data["n_cells"] == len(data["cells"]) == 12
    assert {"dip_pvalue", "forager_fraction", "allocation", "p1_range"} <= set(data["cells"][0])
    assert len(pd.read_csv(tmp_path / "sensitivity_set2.csv")) == 12
    assert sensitivity_map.main(["--store", str(tmp_path / "nothing"), "--experiment", "set2", "--out", str(tmp_path)]) == 2


def test_sensitivity_experiment_is_set2_plus_a_sweep(repo):
    from hydra import compose, initialize_config_module

    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        sens = compose("config", overrides=["+experiment=sensitivity"], return_hydra_config=True)
        set2 = compose("config", overrides=["+experiment=set2"])
    params = sens.hydra.sweeper.params
    assert set(params) == {"algorithm.leave.delta", "swarm.objects", "robot.speed", "seed"}
    assert "0.0015" in params["algorithm.leave.delta"] and "[30,35]" in params["swarm.objects"]
    for group in ("algorithm", "arena", "swarm", "robot", "record"):
        assert sens[group] == set2[group], f"{group} differs from Set II"
    assert sens.timing.search_time == set2.timing.search_time
    assert sens.timing.duration >= 2 * set2.timing.duration  # the paper's 300 s is read inside the runs
