"""Every pipeline on a small real store made by the simulator (short runs, few seeds).

Beyond "it runs": the event log must replay through the VDR to every robot's stored final P1
and P_obj-k (for both pick-up update modes), the deliveries counted from the events must equal
the runs table, and the arena snapshot must conserve the objects of each type.
"""
import json

import pytest

from forage import runs
from forage.config import AlgorithmConfig, ForageConfig, PickupRule, StoreConfig, TimingConfig
from pipelines.base import paths
from pipelines.report import check
from pipelines.__main__ import main

SEEDS = (0, 1, 2)


def _cfg(experiment: str, seed: int, root, update: str = "attempt") -> ForageConfig:
    modified = experiment != "set1"
    # Table VIII/IX deltas for the modified algorithm, Table IV for the original (short runs).
    alg = AlgorithmConfig(name="modified", pickup=PickupRule(update=update)) if modified else AlgorithmConfig(name="original")
    if modified:
        alg.leave.delta = 0.0015
    return ForageConfig(experiment=experiment, seed=seed, algorithm=alg, store=StoreConfig(root=str(root)),
                        timing=TimingConfig(duration=40.0, search_time=8.0))


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    base = tmp_path_factory.mktemp("real")
    root = base / "store"
    runs.execute([_cfg(e, s, root) for e in ("set1", "set2") for s in SEEDS])
    out = base / "out"
    rc = main(["--store", str(root), "--out", str(out), "--experiments", "set1", "set2"])
    return root, out, rc


def _summary(out, exp):
    return json.loads(paths.summary_path(out, exp).read_text())


def test_cli_writes_everything_and_check_passes(real):
    _, out, rc = real
    assert rc == 0
    assert check.problems(out, ["set1", "set2"]) == []
    assert main(["--out", str(out), "--check", "--experiments", "set1", "set2"]) == 0


def _assert_replays(s: dict, quantities: list[str]) -> None:
    assert sorted(s["beyond"]["streaks"]) == sorted(quantities)
    for q in quantities:
        assert s["beyond"]["streaks"][q]["replay_max_abs_error"] == pytest.approx(0.0, abs=1e-12), q


@pytest.mark.parametrize("exp", ["set1", "set2"])
def test_event_log_replays_to_the_stored_final_values(real, exp):
    _assert_replays(_summary(real[1], exp), ["p1"] if exp == "set1" else ["p1", "pobj1", "pobj2"])


def test_trip_update_mode_replays_and_gets_generic_names(tmp_path):
    # algorithm.pickup.update=trip: P_obj-k is updated once per trip assigned type k.
    root, out = tmp_path / "store", tmp_path / "out"
    runs.execute([_cfg("trip", s, root, update="trip") for s in SEEDS[:2]])
    assert main(["--store", str(root), "--out", str(out), "--experiments", "trip"]) == 0
    _assert_replays(_summary(out, "trip"), ["p1", "pobj1", "pobj2"])
    assert paths.figure_path(out, "pobj1_trip").is_file()   # non-paper experiments get generic names


@pytest.mark.parametrize("exp", ["set1", "set2"])
def test_counts_agree_across_tables(real, exp):
    s = _summary(real[1], exp)
    assert s["n_runs"] == len(SEEDS) and s["seeds"] == list(SEEDS)
    assert len(s["foragers"]["counts"]) == len(SEEDS)
    assert all(0 <= k < s["n_robots"] for k in s["foragers"]["counts"])
    d = s["beyond"]["deliveries"]
    assert d["type1"]["matches_runs_table"] and d["type2"]["matches_runs_table"]
    if exp == "set2":
        conf = s["preference"]["confusion"]
        assert sum(v for row in conf.values() for v in row.values()) == len(SEEDS) * s["n_robots"]
        assert s["environment"]["objects_conserved"]
