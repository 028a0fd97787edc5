"""Contact queries (forage/neighbours.py): every fast path against an obvious all-pairs loop.

Every path must give *identical* answers (nearest within reach, ties to the lower index), so
random scenes include exact ties, coincident points, pairs at the edge of reach, inactive
robots, objects off the floor, ignored objects and several trials. Each robot path is forced
by setting the module's thresholds, as tests/test_batch.py does for whole trials. The lower
bounds that the trial loop's clearance relies on are checked to be lower bounds.
"""
from __future__ import annotations

import numpy as np
import pytest

from forage import neighbours

# ---------------------------------------------------------------------------------------------
# The slow, obvious implementations


def brute_robot(pos, active, r):
    """For each robot the nearest other active robot with d2 < r^2, ties to the lower index."""
    B, N, _ = pos.shape
    out = np.full((B, N), -1)
    for b in range(B):
        for i in range(N):
            if not active[b, i]:
                continue
            best = None
            for j in range(N):
                if j == i or not active[b, j]:
                    continue
                dx, dy = pos[b, i, 0] - pos[b, j, 0], pos[b, i, 1] - pos[b, j, 1]
                d2 = dx * dx + dy * dy
                if d2 < r * r and (best is None or d2 < best[0]):
                    best = (d2, j)
            if best is not None:
                out[b, i] = best[1]
    return out


def all_pairs_robot(pos, active, r):
    """``brute_robot`` as one (B, N, N) array of squared distances (fast enough for large N):
    the first j at the minimum distance of each row, among other active robots within r."""
    B, N, _ = pos.shape
    dx = pos[:, :, None, 0] - pos[:, None, :, 0]
    dy = pos[:, :, None, 1] - pos[:, None, :, 1]
    d2 = dx * dx + dy * dy
    ok = active[:, :, None] & active[:, None, :] & ~np.eye(N, dtype=bool) & (d2 < r * r)
    d2 = np.where(ok, d2, np.inf)
    best = d2.min(axis=2, keepdims=True)
    return np.where(np.isfinite(best[..., 0]), (d2 == best).argmax(axis=2), -1)


def brute_object(pos, opos, on_floor, r, ignore):
    B, N, _ = pos.shape
    any_hit, hit, still = np.full((B, N), -1), np.full((B, N), -1), np.zeros((B, N), bool)
    for b in range(B):
        for i in range(N):
            best_any = best = None
            for j in range(opos.shape[1]):
                if not on_floor[b, j]:
                    continue
                dx, dy = pos[b, i, 0] - opos[b, j, 0], pos[b, i, 1] - opos[b, j, 1]
                d2 = dx * dx + dy * dy
                if d2 >= r * r:
                    continue
                if best_any is None or d2 < best_any[0]:
                    best_any = (d2, j)
                if j == ignore[b, i]:
                    still[b, i] = True
                elif best is None or d2 < best[0]:
                    best = (d2, j)
            any_hit[b, i] = -1 if best_any is None else best_any[1]
            hit[b, i] = -1 if best is None else best[1]
    return any_hit, hit, still


def random_case(seed: int):
    """A few trials of robots and objects with exact ties, coincident points and pairs at the
    edge of reach built in."""
    rng = np.random.default_rng(seed)
    B, N, M = int(rng.integers(1, 4)), int(rng.integers(2, 30)), int(rng.integers(1, 40))
    side, r = float(rng.uniform(0.3, 2.0)), float(rng.uniform(0.05, 0.4))
    pos = rng.uniform(-side, side, (B, N, 2))
    pos[:, 1] = pos[:, 0]                                   # coincident robots
    if N > 3:
        pos[:, 2] = pos[:, 3] + [r / 2, 0]                  # robot 3 equidistant from 2 and ...
        pos[:, 0] = pos[:, 3] - [r / 2, 0]                  # ... 0: a tie broken by index
    if N > 5:                                               # robot 5 a hair inside robot 4's reach
        a = rng.uniform(0, 2 * np.pi)
        pos[:, 5] = pos[:, 4] + r * (1 - 1e-15) * np.array([np.cos(a), np.sin(a)])
    if B > 1:
        pos[1, : N // 2] = pos[0, : N // 2]                 # trials with the same positions
    active = rng.random((B, N)) < 0.75
    opos = rng.uniform(-side, side, (B, M, 2))
    if M > 2:
        opos[:, 1] = opos[:, 0]                             # coincident objects: a tie
    on_floor = rng.random((B, M)) < 0.8
    ignore = np.where(rng.random((B, N)) < 0.5, rng.integers(0, M, (B, N)), -1)
    ignore[:, :2] = 0                                       # robots ignoring one of a tied pair
    return pos, active, opos, on_floor, ignore, r


# 60 cases; without ties and coincident points a wrong tie-break would go unnoticed.
CASES = range(60)

# Thresholds that make ``robot_path`` choose each path for any batch.
PATHS = {
    "pairs": dict(DENSE_MAX_ROBOTS=10**9, ROBOT_ROWS_MIN=10**12),
    "rows": dict(DENSE_MAX_ROBOTS=10**9, ROBOT_ROWS_MIN=-1),
    "tree": dict(DENSE_MAX_ROBOTS=0, TREE_MAX_ROBOTS=10**9),
    "grid": dict(DENSE_MAX_ROBOTS=0, TREE_MAX_ROBOTS=0),
}


@pytest.fixture(params=list(PATHS))
def path(request, monkeypatch):
    for k, v in PATHS[request.param].items():
        monkeypatch.setattr(neighbours, k, v)
    return request.param


def search(pos, active, r, step_len=0.01):
    """The step's robot search for one set of positions: (B, N) local index of the neighbour."""
    B, N, _ = pos.shape
    contacts = neighbours.robot_search(B, N, r, np.full(B * N, step_len))
    xy = np.ascontiguousarray(pos.reshape(-1, 2).T)
    flat = contacts(xy, active.ravel(), 1, np.empty(0, np.int64), np.full(B * N, -np.inf))
    rows = np.arange(B * N) // N
    assert ((flat < 0) | (flat // N == rows)).all()         # a neighbour of the same trial
    return np.where(flat >= 0, flat % N, -1).reshape(B, N)


# ---------------------------------------------------------------------------------------------
# Robots


def test_the_paths_chosen_with_the_shipped_thresholds():
    assert neighbours.robot_path(1, 15) == "pairs"          # one Set II trial
    assert neighbours.robot_path(20, 15) == "pairs"         # the mission's sweep
    assert neighbours.robot_path(1000, 15) == "rows"
    assert neighbours.robot_path(1, 1000) == "tree"
    assert neighbours.robot_path(10, 100) == "tree"
    assert neighbours.robot_path(1, 10000) == "grid"


def test_every_robot_path_equals_the_all_pairs_loop(path):
    hits = 0
    for seed in CASES:
        pos, active, _, _, _, r = random_case(seed)
        assert neighbours.robot_path(*active.shape) == path
        want = brute_robot(pos, active, r)
        np.testing.assert_array_equal(search(pos, active, r), want, err_msg=f"case {seed}")
        hits += (want >= 0).sum()
    assert hits > 100   # the cases have contacts to get right


def test_the_all_pairs_array_equals_the_all_pairs_loop():
    for seed in CASES:
        pos, active, _, _, _, r = random_case(seed)
        np.testing.assert_array_equal(all_pairs_robot(pos, active, r), brute_robot(pos, active, r))


@pytest.mark.parametrize("B, N", [(1, 400), (3, 150)])
def test_every_robot_path_equals_all_pairs_on_large_crowded_trials(path, B, N):
    rng = np.random.default_rng(N)
    r = 0.08
    side = 0.04 * np.sqrt(N)                                # about two neighbours in reach each
    pos = rng.uniform(-side, side, (B, N, 2))
    pos[:, 1::7] = pos[:, ::7][:, : pos[:, 1::7].shape[1]]   # coincident robots
    pos[-1] = np.round(pos[-1], 2)                          # a lattice: many exact ties
    active = rng.random((B, N)) < 0.9
    want = all_pairs_robot(pos, active, r)
    assert (want >= 0).mean() > 0.5
    np.testing.assert_array_equal(search(pos, active, r), want)


def test_trials_far_apart_or_on_the_same_spot_are_never_paired(path):
    """Robots of different trials at the same positions, or at opposite edges of the arena
    (where the tree's shifted trials meet), are not each other's neighbours."""
    pos = np.array([[[0.0, 0.0], [5.0, 0.0], [-5.0, 1.0]],
                    [[0.0, 0.0], [-5.0, 0.0], [5.0, 1.0]],
                    [[0.03, 0.0], [5.0, 0.0], [-5.0, 1.0]]])
    active = np.ones((3, 3), bool)
    np.testing.assert_array_equal(search(pos, active, 0.1), np.full((3, 3), -1))
    pos[0, 2] = [0.05, 0.0]
    np.testing.assert_array_equal(search(pos, active, 0.1), [[2, -1, 0], [-1, -1, -1], [-1, -1, -1]])


def test_trials_in_a_small_area_are_never_paired(path):
    """All robots of every trial within a fraction of the reach of the origin: only robots of
    the same trial are neighbours (the tree's shift between trials must exceed the reach)."""
    rng = np.random.default_rng(4)
    pos = rng.uniform(-0.01, 0.01, (4, 5, 2))
    active = np.ones((4, 5), bool)
    active[1:, 1:] = False                                  # trials 1-3: one active robot each
    want = all_pairs_robot(pos, active, 0.1)
    assert (want[0] >= 0).all() and (want[1:] == -1).all()
    np.testing.assert_array_equal(search(pos, active, 0.1), want)


@pytest.mark.parametrize("B", [1, 3])
def test_pairs_at_the_edge_of_reach(path, B):
    """Pairs a few units in the last place inside and outside the reach, in shifted trials
    too: the formula decides, whatever the tree's own arithmetic makes of them."""
    rng = np.random.default_rng(B)
    r, n = 0.08, 200
    centre = rng.uniform(-40, 40, (B, n, 2))
    a = rng.uniform(0, 2 * np.pi, (B, n))
    d = r * (1 + rng.integers(-6, 7, (B, n)) * 2.0 ** -52)
    pos = np.concatenate([centre, centre + d[..., None] * np.stack([np.cos(a), np.sin(a)], axis=2)], axis=1)
    active = np.ones(pos.shape[:2], bool)
    want = all_pairs_robot(pos, active, r)
    assert 0.2 < (want >= 0).mean() < 0.8
    np.testing.assert_array_equal(search(pos, active, r), want)


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")   # inf - inf, on the dense paths
def test_a_robot_at_a_non_finite_position_takes_no_part(path):
    pos = np.array([[[0.0, 0.0], [0.05, 0.0], [np.nan, 0.0], [0.02, np.inf]]])
    active = np.ones((1, 4), bool)
    np.testing.assert_array_equal(search(pos, active, 0.1), [[1, 0, -1, -1]])


def test_robot_queries_by_clearance_never_miss_a_contact(path):
    """Robots moving one step length a step in straight lines (so pairs close in at up to two
    step lengths a step), leaving the nest and coming back to rest, over many steps: the answer
    of every step is the all-pairs answer (on the ``rows`` path only robots whose clearance ran
    out are queried)."""
    rng = np.random.default_rng(12)
    B, N, r, step_len, half = 3, 40, 0.08, 0.01, 0.6
    pos = rng.uniform(-half, half, (B, N, 2))
    a = rng.uniform(0, 2 * np.pi, (B, N))
    h = np.stack([np.cos(a), np.sin(a)], axis=2)
    active = rng.random((B, N)) < 0.5
    contacts = neighbours.robot_search(B, N, r, np.full(B * N, step_len))
    clear = np.full(B * N, -np.inf)
    hits = skipped = 0
    for step in range(1, 400):
        nxt = pos + step_len * h
        out = np.abs(nxt) > half                             # off the box: turn back instead
        h = np.where(out, -h, h)
        pos = np.where(active[..., None] & ~out, nxt, pos)    # resting robots stay
        leave = ~active & (rng.random((B, N)) < 0.03)
        active = (active & (rng.random((B, N)) > 0.01)) | leave
        xy = np.ascontiguousarray(pos.reshape(-1, 2).T)
        before = clear.copy()
        got = contacts(xy, active.ravel(), step, leave.ravel().nonzero()[0], clear)
        want = brute_robot(pos, active, r)
        np.testing.assert_array_equal(np.where(got >= 0, got % N, -1).reshape(B, N), want, err_msg=f"step {step}")
        hits += (want >= 0).sum()
        skipped += (active.ravel() & (before >= step)).sum()
    assert hits > 500
    assert (skipped > 1000) == (path == "rows")              # the clearance did skip queries


def test_the_rows_distance_bound_is_the_nearest_distance():
    """``rows`` path: d2min is the exact squared distance to the nearest other active robot
    (the trial loop's clearance relies on it), or > 1e17 for the only active robot of a trial."""
    for seed in CASES:
        pos, active, _, _, _, r = random_case(seed)
        B, N, _ = pos.shape
        rows = active.ravel().nonzero()[0]
        xy = np.ascontiguousarray(pos.reshape(-1, 2).T)
        other, d2min = neighbours._rows_contacts(xy, active.ravel(), r, rows, B, N)
        want = brute_robot(pos, active, r).ravel()[rows]
        np.testing.assert_array_equal(np.where(other >= 0, other % N, -1), want)
        flat = pos.reshape(-1, 2)
        for q, i in enumerate(rows):
            b = i // N
            others = [b * N + j for j in range(N) if active[b, j] and b * N + j != i]
            true = min((float(((flat[i] - flat[k]) ** 2).sum()) for k in others), default=np.inf)
            assert d2min[q] == pytest.approx(true, rel=1e-12) if np.isfinite(true) else d2min[q] > 1e17


# ---------------------------------------------------------------------------------------------
# Objects


def test_object_contacts_chooses_its_class_once_by_objects_a_trial(monkeypatch):
    """``object_contacts`` is the one factory: the dense class up to DENSE_MAX_OBJECTS objects
    a trial, the grid class above, either when forced; the class alone decides the path."""
    monkeypatch.setattr(neighbours, "DENSE_MAX_OBJECTS", 4)
    rng = np.random.default_rng(0)
    for M, cls in ((4, neighbours.DenseObjects), (5, neighbours.GridObjects)):
        opos, on = rng.uniform(-1, 1, (2, M, 2)), np.ones((2, M), bool)
        assert neighbours.object_path(M) == ("grid" if cls is neighbours.GridObjects else "dense")
        assert type(neighbours.object_contacts(opos, on, 0.1, 1.0)) is cls
        assert type(neighbours.object_contacts(opos, on, 0.1, 1.0, grid=True)) is neighbours.GridObjects
        assert type(neighbours.object_contacts(opos, on, 0.1, 1.0, grid=False)) is neighbours.DenseObjects
    assert not hasattr(neighbours.object_contacts(opos, on, 0.1, 1.0), "grid")


@pytest.mark.parametrize("grid", [False, True])
def test_object_query_equals_all_pairs_loop(grid):
    hits = ignored = 0
    for seed in CASES:
        pos, _, opos, on_floor, ignore, r = random_case(seed)
        B, N, _ = pos.shape
        want = brute_object(pos, opos, on_floor, r, ignore)
        oc = neighbours.object_contacts(opos, on_floor, r, 3.0, grid=grid)
        qxy = np.ascontiguousarray(pos.reshape(-1, 2).T)
        got = oc.query_xy(qxy, np.repeat(np.arange(B), N), ignore.ravel())
        for w, g, name in zip(want, got, ("any_hit", "hit", "still")):
            np.testing.assert_array_equal(g.reshape(B, N), w, err_msg=f"case {seed}: {name}")
        hits += (want[0] >= 0).sum()
        ignored += want[2].sum()
    assert hits > 100 and ignored > 20


@pytest.mark.parametrize("grid", [False, True])
def test_incremental_object_index_equals_a_fresh_one(grid):
    """Pick-ups and placements reported to ObjectContacts give the answers of an index built
    from scratch on the current arrays (grid: across index rebuilds too)."""
    rng = np.random.default_rng(7)
    B, M, r, half = 3, 120, 0.1, 1.0
    opos = rng.uniform(-half, half, (B, M, 2))
    on_floor = np.ones((B, M), bool)
    oc = neighbours.object_contacts(opos, on_floor, r, half, cell=0.15, grid=grid, rebuild=5)
    q = rng.uniform(-half, half, (400, 2))
    qb = rng.integers(0, B, 400)
    ign = rng.integers(-1, M, 400)
    for _ in range(12):
        b, j = rng.integers(0, B, 4), rng.integers(0, M, 4)
        on_floor[b, j] = False
        oc.picked(b, j)
        bp, jp = rng.integers(0, B), rng.integers(0, M)
        x, y = rng.uniform(-half, half, 2)
        opos[bp, jp] = x, y
        on_floor[bp, jp] = True
        oc.placed(np.array([bp]), np.array([jp]), np.array([x]), np.array([y]))
        fresh = neighbours.object_contacts(opos, on_floor, r, half, cell=0.15, grid=grid)
        a = oc.query_xy(q.T.copy(), qb, ign)
        f = fresh.query_xy(q.T.copy(), qb, ign)
        for u, v in zip(a[:3], f[:3]):
            np.testing.assert_array_equal(u, v)
        pts = rng.uniform(-half, half, (B, 50, 2))
        np.testing.assert_array_equal(oc.occupied(pts[..., 0], pts[..., 1], np.arange(B), 0.1),
                                      fresh.occupied(pts[..., 0], pts[..., 1], np.arange(B), 0.1))
        occ = oc.occupied(pts[..., 0], pts[..., 1], np.arange(B), 0.1)
        assert [oc.occupied_at(*pts[b, k], b, 0.1) for b in range(B) for k in range(50)] == occ.ravel().tolist()
    assert (a[0] >= 0).sum() > 20


@pytest.mark.parametrize("grid", [False, True])
def test_object_distance_bound_is_a_lower_bound(grid):
    rng = np.random.default_rng(3)
    B, M, half = 2, 200, 1.5
    opos = rng.uniform(-half, half, (B, M, 2))
    on_floor = rng.random((B, M)) < 0.7
    oc = neighbours.object_contacts(opos, on_floor, 0.07, half, cell=0.2, grid=grid)
    q = rng.uniform(-half, half, (500, 2))
    qb = rng.integers(0, B, 500)
    *_, d2min = oc.query_xy(q.T.copy(), qb, np.full(500, -1))
    d = opos[qb] - q[:, None, :]
    true = np.where(on_floor[qb], (d ** 2).sum(-1), np.inf).min(axis=1)
    assert (d2min <= true * (1 + 1e-12)).all()
    if not grid:
        np.testing.assert_allclose(d2min, true, rtol=1e-12)
    else:
        np.testing.assert_allclose(d2min, np.minimum(true, 0.2 ** 2), rtol=1e-12)


def test_occupied_equals_all_pairs_loop():
    rng = np.random.default_rng(11)
    B, M, half, dist = 3, 60, 1.0, 0.2
    opos = rng.uniform(-half, half, (B, M, 2))
    on_floor = rng.random((B, M)) < 0.6
    pts = rng.uniform(-half, half, (B, 40, 2))
    want = np.zeros((B, 40), bool)
    for b in range(B):
        for k in range(40):
            for j in range(M):
                dx, dy = pts[b, k] - opos[b, j]
                want[b, k] |= bool(on_floor[b, j] and dx * dx + dy * dy < dist * dist)
    assert want.any() and not want.all()
    for grid in (False, True):
        oc = neighbours.object_contacts(opos, on_floor, 0.1, half, cell=dist, grid=grid)
        np.testing.assert_array_equal(oc.occupied(pts[..., 0], pts[..., 1], np.arange(B), dist), want)
        for b in range(B):     # one set of points (a respawn's pool) takes its own path
            got = oc.occupied(pts[b:b + 1, :, 0], pts[b:b + 1, :, 1], np.array([b]), dist)
            np.testing.assert_array_equal(got, want[b:b + 1])


# ---------------------------------------------------------------------------------------------
# Shared pieces


def test_pairs_within_equals_all_pairs_loop():
    rng = np.random.default_rng(5)
    a, b = rng.uniform(-3, 3, (300, 2)), rng.uniform(-3, 3, (200, 2))
    ga, gb = rng.integers(0, 3, 300), rng.integers(0, 3, 200)
    for table in (True, False):      # the table of cell starts, or binary search (a large grid)
        with pytest.MonkeyPatch.context() as m:
            if not table:
                m.setattr(neighbours, "GRID_TABLE_MAX", 0)
            i, j, d2 = neighbours.pairs_within(a, b, 0.4, ga, gb)
        got = set(zip(i.tolist(), j.tolist()))
        want = {(p, q) for p in range(300) for q in range(200)
                if ga[p] == gb[q] and ((a[p] - b[q]) ** 2).sum() < 0.16}
        assert got == want and len(want) > 50
        np.testing.assert_allclose(d2, ((a[i] - b[j]) ** 2).sum(-1), rtol=1e-12)


def test_nearest_per_row_breaks_ties_by_the_lower_column():
    rows = np.array([0, 0, 0, 2, 2, 3])
    cols = np.array([5, 2, 9, 4, 1, 7])
    d2 = np.array([1.0, 1.0, 3.0, 0.5, 0.7, 2.0])
    np.testing.assert_array_equal(neighbours.nearest_per_row(rows, cols, d2, 5), [2, -1, 4, 7, -1])
    # One candidate column a row (the unsorted shortcut), a pair given twice, and one row with two.
    for rows, cols, want in (([3, 0, 2], [1, 4, 0], [4, -1, 0, 1]), ([1, 1, 2], [3, 3, 0], [-1, 3, 0, -1]),
                             ([2, 0, 2], [3, 1, 0], [1, -1, 0, -1])):
        got = neighbours.nearest_per_row(np.array(rows), np.array(cols), np.array([0.5, 0.5, 0.5]), 4)
        np.testing.assert_array_equal(got, want)
