"""Trials as a batch axis, and the fast paths of the step (issue 5, docs/performance.md).

A trial's records must be identical, bit for bit, whether it runs alone or at any position of
a batch, whatever block of draws is used, and whichever internal path ran (dense or grid
neighbour search, robot queries by clearance or not). The sweep command must give the same
store through forage's batching launcher as through Hydra's basic launcher (one job at a time
through the task function), and composing a sweep once per seed group must give the configs
that composing every job gives.
"""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hydra import initialize_config_module
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from hydra.types import RunMode

from forage import launcher, neighbours, phases, policies, store, trial
from forage.arena import Arena
from forage.model import Model
from conftest import assert_same_record

SHORT = ("timing.duration=40", "timing.search_time=10")
ALGORITHMS = {
    "original": ("+experiment=set1",) + SHORT,
    "modified-attempt": ("+experiment=set2",) + SHORT,
    "modified-trip": ("+experiment=set2", "algorithm.pickup.update=trip") + SHORT,
}
SEEDS = (5, 6, 7)


def assert_eventful(recs) -> None:
    """The records contain every kind of event, so an equality is not vacuous."""
    kinds = set(np.concatenate([r.events["kind"] for r in recs]).tolist())
    assert kinds >= set(range(len(trial.EVENT_KINDS))), f"event kinds seen: {kinds}"   # fail, join: schedules
    assert sum(sum(r.delivered) for r in recs) > 0


@pytest.fixture(scope="module")
def alone(compose):
    """name -> {seed: record of the trial run alone (B=1)}."""
    out = {}
    for name, overrides in ALGORITHMS.items():
        model = Model.from_config(compose(*overrides))
        out[name] = (model, {s: trial.run(model, [s])[0] for s in SEEDS})
    return out


@pytest.mark.parametrize("name", ALGORITHMS)
def test_a_trial_is_the_same_alone_and_at_every_position_of_a_batch(alone, name):
    model, solo = alone[name]
    assert_eventful(solo.values())
    for shift in range(len(SEEDS)):
        order = SEEDS[shift:] + SEEDS[:shift]            # every seed at positions 0, 1, 2
        for pos, rec in enumerate(trial.run(model, list(order))):
            assert rec.seed == order[pos]
            assert_same_record(rec, solo[rec.seed], f"{name}: seed {rec.seed} at position {pos} of {order}")


def test_a_trial_is_the_same_in_a_larger_batch_with_a_repeated_seed(alone):
    model, solo = alone["modified-attempt"]
    recs = trial.run(model, [9, 6, 9, 5, 6])
    assert_same_record(recs[1], solo[6], "seed 6 at position 1")
    assert_same_record(recs[3], solo[5], "seed 5 at position 3")
    assert_same_record(recs[0], recs[2], "seed 9 twice")


@pytest.mark.parametrize("block", [1, 7])
def test_the_block_of_draws_does_not_change_the_records(alone, block):
    model, solo = alone["modified-trip"]
    for rec in trial.run(model, list(SEEDS[:2]), block=block):
        assert_same_record(rec, solo[rec.seed], f"block={block}")


# -- internal paths ---------------------------------------------------------------------------

# 80 robots and 350 objects on the paper's densities, short: big enough that every path can run.
WIDE = ("+experiment=set2", "swarm.robots=80", "swarm.objects=[160,190]", "arena.side=6.9",
        "arena.nest_radius=0.7", "swarm.capability=[0.3,1.0]", "algorithm.leave.p_initial=0.08",
        "timing.duration=30", "timing.search_time=10")
PATHS = {
    # dense everywhere, every robot queried every step
    "dense": dict(DENSE_MAX_ROBOTS=10**9, DENSE_MAX_OBJECTS=10**9, ROBOT_ROWS_MIN=10**12),
    # dense, robots queried by clearance
    "rows": dict(DENSE_MAX_ROBOTS=10**9, DENSE_MAX_OBJECTS=10**9, ROBOT_ROWS_MIN=-1),
    # grids for robots and objects, the object grid rebuilt often
    "grid": dict(DENSE_MAX_ROBOTS=0, TREE_MAX_ROBOTS=0, DENSE_MAX_OBJECTS=0, GRID_REBUILD=3),
    # the robots' cKDTree (the objects dense)
    "tree": dict(DENSE_MAX_ROBOTS=0, TREE_MAX_ROBOTS=10**9),
}


def run_with(monkeypatch, model, seeds, **knobs):
    """Records with module knobs set, and how many step queries went through a grid."""
    calls = {"grid": 0}

    def counting(f):
        def g(*a, **k):
            calls["grid"] += 1
            return f(*a, **k)
        return g

    with monkeypatch.context() as m:
        for k, v in knobs.items():
            m.setattr(next(mod for mod in (phases, trial, neighbours) if hasattr(mod, k)), k, v)
        m.setattr(neighbours.GridObjects, "_pairs_grid", counting(neighbours.GridObjects._pairs_grid))
        m.setattr(neighbours, "_grid_contacts", counting(neighbours._grid_contacts))
        return trial.run(model, seeds), calls["grid"]


def test_records_do_not_depend_on_the_neighbour_search_path(compose, monkeypatch):
    model = Model.from_config(compose(*WIDE))
    ref, grid_calls = run_with(monkeypatch, model, [1, 2], **PATHS["dense"])
    assert grid_calls == 0
    assert_eventful(ref)
    for name in ("rows", "tree", "grid"):
        recs, grid_calls = run_with(monkeypatch, model, [1, 2], **PATHS[name])
        assert (grid_calls > 0) == (name == "grid")
        for a, b in zip(recs, ref):
            assert_same_record(a, b, f"path {name}")


def test_paths_agree_in_a_crowded_batch(compose, monkeypatch):
    """Many robot contacts, claims and respawns per step, several trials."""
    model = Model.from_config(compose("+experiment=set2", "arena.side=1.6", "swarm.robots=30",
                                      "swarm.objects=[12,12]", "swarm.capability=[0.8,1.0]",
                                      "algorithm.leave.p_initial=0.08", "timing.duration=30",
                                      "timing.search_time=10"))
    ref, _ = run_with(monkeypatch, model, [0, 1, 2], **PATHS["dense"])
    assert_eventful(ref)
    for name in ("rows", "tree", "grid"):
        for a, b in zip(run_with(monkeypatch, model, [0, 1, 2], **PATHS[name])[0], ref):
            assert_same_record(a, b, f"crowded, path {name}")


def test_testing_every_candidate_of_a_pool_gives_the_same_respawns(compose, monkeypatch):
    """A respawn tests the first FIRST_CANDIDATES of a pool, then the rest: with one first
    candidate the fallback runs often, with POOL never; the records are the same."""
    model = Model.from_config(compose("+experiment=set2", "arena.side=1.6", "swarm.robots=30",
                                      "swarm.objects=[40,40]", "swarm.capability=[0.8,1.0]",
                                      "algorithm.leave.p_initial=0.08", "timing.duration=30",
                                      "timing.search_time=10"))
    ref, _ = run_with(monkeypatch, model, [0, 1, 2], FIRST_CANDIDATES=trial.POOL)
    assert sum(sum(r.delivered) for r in ref) > 10
    fallbacks = []
    real = phases._first_free

    def first_free(par, world, pools, b):
        found, k = real(par, world, pools, b)
        fallbacks.append(int((k >= neighbours.FIRST_CANDIDATES).sum()))
        return found, k

    monkeypatch.setattr(phases, "_first_free", first_free)
    recs, _ = run_with(monkeypatch, model, [0, 1, 2], FIRST_CANDIDATES=1)
    assert sum(fallbacks) > 0
    for a, b in zip(recs, ref):
        assert_same_record(a, b, "first candidates")


def test_the_observer_gets_copies_the_loop_does_not_write(compose):
    """The loop updates its arrays in place; what an observer was handed stays as it was."""
    model = Model.from_config(compose("+experiment=set2", *SHORT))
    kept = []

    def observer(step, swarm, objects):
        kept.append((swarm, {f: getattr(swarm, f).copy() for f in ("pos", "heading", "phase", "p1", "pobj", "trips")}))

    trial.run(model, [0, 1], observer=observer)
    changed = 0
    for swarm, snap in kept:
        for f, v in snap.items():
            np.testing.assert_array_equal(getattr(swarm, f), v)
        changed += not np.array_equal(snap["pos"], kept[-1][1]["pos"])
    assert changed > 0


# -- object placement ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape, half, nest", [("square", 1.5, 0.3), ("circle", 1.0, 0.7)])
def test_floor_pools_are_the_pools_sample_floor_returns(shape, half, nest):
    """Bulk-drawn pools equal successive ``sample_floor`` calls, top-ups included (the circle
    with a large nest keeps a third of its candidates, so pools often need topping up)."""
    arena = Arena(shape, half, nest)
    pools = trial._FloorPools(arena, np.random.default_rng(3), 0.035)
    rng = np.random.default_rng(3)
    for k in range(200):
        np.testing.assert_array_equal(pools.next(), arena.sample_floor(rng, trial.POOL, 0.035), err_msg=f"pool {k}")


def place_one_by_one(arena, rng, n, r_obj, gap):
    """The obvious sequential rule: draw candidates pool by pool, keep one if it overlaps none."""
    kept, dist2 = [], (2 * r_obj + gap) ** 2
    pool = []
    while len(kept) < n:
        if not pool:
            pool = list(arena.sample_floor(rng, trial.POOL, r_obj + gap))
        p = pool.pop(0)
        if all((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 >= dist2 for q in kept):
            kept.append(p)
    return np.array(kept)


@pytest.mark.parametrize("n", [65, 900])
def test_initial_placement_equals_the_one_by_one_rule(n):
    arena = Arena("square", 1.5, 0.3)
    fast = trial._place_initial(arena, np.random.default_rng(n), n, 0.025, 0.01)
    slow = place_one_by_one(arena, np.random.default_rng(n), n, 0.025, 0.01)
    np.testing.assert_array_equal(fast, slow)
    d = fast[:, None, :] - fast[None, :, :]
    d2 = (d ** 2).sum(-1) + np.eye(n) * 1e9
    assert d2.min() >= 0.06 ** 2          # no overlap; 900 objects make rejections frequent


# -- the sweep command ----------------------------------------------------------------------------


@pytest.fixture
def loader_and_master():
    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        loader = GlobalHydra.instance().config_loader()
        yield loader, lambda *o: loader.load_configuration("config", overrides=list(o), run_mode=RunMode.MULTIRUN)


def test_composing_once_per_seed_group_equals_composing_every_job(loader_and_master):
    loader, master_of = loader_and_master
    master = master_of("+experiment=set2")
    jobs = [["+experiment=set2", f"seed={s}"] for s in range(4)]
    jobs += [["+experiment=set2", "swarm.robots=12", f"seed={s}"] for s in range(3)]
    jobs += [["+experiment=set2", "seed=4", "timing.duration=60"]]
    fast = launcher.compose_jobs(loader, master, jobs)
    slow = [launcher.job_config(loader.load_sweep_config(master, j)) for j in jobs]
    assert fast == slow
    assert [c["seed"] for c in fast] == [0, 1, 2, 3, 0, 1, 2, 4]
    assert {c["swarm"]["robots"] for c in fast} == {15, 12}


def test_a_seed_group_without_interpolations_is_composed_once(loader_and_master, monkeypatch):
    loader, master_of = loader_and_master
    master = master_of("+experiment=set2")
    jobs = [["+experiment=set2", f"seed={s}"] for s in range(5)] + [["+experiment=set2", "seed=1", "swarm.robots=9"]]
    calls = []
    real = loader.load_sweep_config
    monkeypatch.setattr(loader, "load_sweep_config", lambda m, o: calls.append(tuple(o)) or real(m, o))
    fast = launcher.compose_jobs(loader, master, jobs)
    assert len(calls) == 1                 # one per choice of groups: both cells share +experiment=set2
    monkeypatch.undo()
    assert fast == [launcher.job_config(loader.load_sweep_config(master, j)) for j in jobs]


def test_a_config_that_depends_on_the_seed_is_resolved_job_by_job(loader_and_master):
    """A value interpolating the seed resolves per job, after the job's seed (as Hydra resolves it)."""
    # An experiment file whose store.root interpolates the seed (registered under a name no
    # real experiment uses).
    ConfigStore.instance().store(group="experiment", name="_seed_in_root", package="_global_",
                                 node={"store": {"root": "out/${seed}"}})
    loader, master_of = loader_and_master
    jobs = [["+experiment=_seed_in_root", f"seed={s}"] for s in range(3)]
    master = master_of("+experiment=_seed_in_root")
    fast = launcher.compose_jobs(loader, master, jobs)
    assert [c["store"]["root"] for c in fast] == ["out/0", "out/1", "out/2"]
    assert fast == [launcher.job_config(loader.load_sweep_config(master, j)) for j in jobs]


# -- against the per-robot reference --------------------------------------------------------------


@pytest.fixture(scope="module")
def reference(repo):
    """bench/reference.py: the model as a plain per-robot Python loop (not part of the package)."""
    spec = importlib.util.spec_from_file_location("forage_bench_reference", repo / "bench" / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


THRESHOLD = ("+experiment=set1", "algorithm=threshold")
REFERENCE_CASES = dict(ALGORITHMS, **{
    "circle": ("+experiment=set2", "arena=circle", "algorithm.pickup.update=trip") + SHORT,
    "crowded": ("+experiment=set2", "arena.side=1.6", "swarm.robots=30", "swarm.objects=[12,12]",
                "swarm.capability=[0.8,1.0]", "algorithm.leave.p_initial=0.08") + SHORT,
    "constant": ("+experiment=set1", "algorithm.leave.rule=constant", "algorithm.leave.delta=0.002") + SHORT,
    "fixed-uniform": ("+experiment=set2", "algorithm.leave.rule=fixed", "algorithm.pickup.rule=constant",
                      "algorithm.assign=uniform") + SHORT,
    # docs/model.md sec. 6: leaving on the nest's energy deficit, no P1.
    "threshold-step": THRESHOLD + SHORT,
    "threshold-sigmoid": THRESHOLD + ("algorithm.threshold.response=sigmoid",) + SHORT,
    # zero thresholds, and deliveries worth enough to bring the deficit back to 0 (no one leaves
    # at a deficit equal to the threshold)
    "threshold-zero": THRESHOLD + ("algorithm.threshold.range=[0.0,0.0]", "nest.energy_per_item=3") + SHORT,
    # the default xi and phi: in 40 s some thresholds reach both bounds of the range
    "threshold-learn": THRESHOLD + ("algorithm.threshold.learn=true",) + SHORT,
    "threshold-sigmoid-learn": THRESHOLD + ("algorithm.threshold.response=sigmoid", "algorithm.threshold.learn=true",
                                            "algorithm.threshold.range=[1.0,3.0]", "algorithm.threshold.bounds=[0.5,3.5]",
                                            "algorithm.threshold.steepness=4", "nest.cost_out=0.05") + SHORT,
})
SCHEDULE_CASES = {  # the rate supply (docs/model.md sec. 1) and the schedules (sec. 7)
    "rate": ("+experiment=set1", "supply=rate", "supply.rate=0.3", "supply.initial=3") + SHORT,
    "rate-set2": ("+experiment=set2", "supply=rate", "supply.rate=[0.1,0.5]", "supply.initial=[0,4]") + SHORT,
    "supply-schedule": ("+experiment=set2", "supply=rate", "supply.initial=2",
                        "supply.schedule=[[0,0.5],[10,0.02],[25,[0.3,1.0]]]") + SHORT,
    "swarm-schedule": ("+experiment=set1", "swarm.robots=25", "swarm.schedule=[[0,10],[8,20],[20,4],[30,9]]",
                       "algorithm.leave.p_initial=0.08") + SHORT,
    "swarm-rate-trip": ("+experiment=set2", "supply=rate", "supply.rate=0.4", "swarm.robots=20", "algorithm.pickup.update=trip",
                        "swarm.schedule=[[0,12],[15,6],[25,14]]", "algorithm.leave.p_initial=0.08") + SHORT,
    "threshold-swarm": THRESHOLD + ("algorithm.threshold.learn=true", "swarm.robots=20", "nest.cost_resting=0.05",
                                    "swarm.schedule=[[0,8],[12,20],[24,3]]") + SHORT,
    "leave-schedule": ("+experiment=set2", "algorithm.leave.rule=fixed",
                       "algorithm.leave.schedule=[[0,0.01],[12.05,0.08],[30,0.0]]") + SHORT,
    "all-three": ("+experiment=set1", "supply=rate", "supply.schedule=[[0,0.2],[20,1.0]]", "swarm.robots=18",
                  "swarm.schedule=[[0,15],[10,5],[30,8]]", "algorithm.leave.rule=fixed",
                  "algorithm.leave.schedule=[[0,0.08],[25,0.02]]") + SHORT,
}
REFERENCE_CASES.update(SCHEDULE_CASES)
LEARNING = {"threshold-learn", "threshold-sigmoid-learn"}


@pytest.mark.parametrize("name", REFERENCE_CASES)
def test_the_vectorised_batch_equals_the_per_robot_reference(compose, reference, name):
    """The fast step (batched, sparse phases, clearance-skipped queries) against the obvious
    one-robot-at-a-time loop: the same records, value for value, the nest's energy included.

    Every float is compared exactly: the reference does the same float operations in the same
    order (the energy spent is summed step by step, dt * cost x robots; the learnt threshold is
    theta + change * dt, then clipped), so equal leave decisions give equal values."""
    model = Model.from_config(compose(*REFERENCE_CASES[name]))
    fast = trial.run(model, [3, 4])
    assert_eventful(fast)
    if name in LEARNING:
        assert any(not np.array_equal(r.robots["threshold"], r.robots["threshold_final"]) for r in fast)
    if model.swarm_schedule is not None:
        assert {trial.FAIL, trial.JOIN} & set(np.concatenate([r.events["kind"] for r in fast]).tolist())
    for rec in fast:
        ref = reference.run_trial(model, rec.seed)
        assert (rec.delivered, rec.n_steps) == (ref.delivered, ref.n_steps)
        for table in store.HASHED:   # every data table of the store
            a, b = getattr(rec, table), getattr(ref, table)
            assert list(a) == list(b), f"{name}: {table} columns"
            for col in a:
                x, y = np.asarray(a[col]), np.asarray(b[col]).astype(np.asarray(a[col]).dtype)
                assert x.shape == y.shape, f"{name} seed {rec.seed}: {table}.{col} length"
                assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{name} seed {rec.seed}: {table}.{col}"


def test_the_reference_response_probability_is_the_cores_in_floating_point(reference):
    """The reference's scalar sigmoid equals ``policies.response_probability`` bit for bit,
    edge cases included (no stimulus: 0; zero threshold under stimulus: 1; overflow: 0), so
    the two make the same leave decision for every uniform. The steepness is passed as the core
    passes it, one per robot (an array): with a scalar exponent numpy takes shortcuts (x * x
    for 2, sqrt for 0.5) that differ from pow, and from Python's **, by an ulp."""
    rng = np.random.default_rng(0)
    s = np.concatenate([[0.0, -1.0, 1e-300, 1e-16, 1.0, 4.0, 1e300], rng.uniform(0, 10, 200)])
    theta = np.concatenate([[0.0, 1e-300, 0.5, 1.0, 4.0, 1e300], rng.uniform(0, 4, 200)])
    for n in (0.5, 1.0, 2.0, 2.5, 4.0):
        core = policies.response_probability(s[:, None], theta[None, :], np.full((s.size, theta.size), n))
        ref = np.array([[reference._response_probability(float(a), float(b), n) for b in theta] for a in s])
        np.testing.assert_array_equal(ref, core, err_msg=f"steepness {n}")
