"""Contact queries (forage/neighbours.py): every path against an obvious all-pairs loop.

The dense and grid paths must give *identical* answers (nearest within reach, ties to the lower
index), so random cases include exact ties, coincident points, inactive robots, objects off the
floor, ignored objects and several trials. The lower bounds that the trial loop's clearance
relies on are checked to be lower bounds.
"""
from __future__ import annotations

import numpy as np
import pytest

from forage import neighbours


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
    """A few trials of robots and objects with exact ties and coincident points built in."""
    rng = np.random.default_rng(seed)
    B, N, M = int(rng.integers(1, 4)), int(rng.integers(2, 30)), int(rng.integers(1, 40))
    side, r = float(rng.uniform(0.3, 2.0)), float(rng.uniform(0.05, 0.4))
    pos = rng.uniform(-side, side, (B, N, 2))
    pos[:, 1] = pos[:, 0]                                   # coincident robots
    if N > 3:
        pos[:, 2] = pos[:, 3] + [r / 2, 0]                  # robot 3 equidistant from 2 and ...
        pos[:, 0] = pos[:, 3] - [r / 2, 0]                  # ... 0: a tie broken by index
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


@pytest.mark.parametrize("method", ["dense", "dense-3d", "grid"])
def test_nearest_robot_equals_all_pairs_loop(method, monkeypatch):
    if method == "dense-3d":   # the (B, N, N) layout instead of the pairs i < j
        monkeypatch.setattr(neighbours, "PAIRS_MAX", 0)
    hits = 0
    for seed in CASES:
        pos, active, _, _, _, r = random_case(seed)
        want = brute_robot(pos, active, r)
        got = neighbours.nearest_robot(pos, active, r, method=method.split("-")[0])
        np.testing.assert_array_equal(got, want, err_msg=f"case {seed}")
        hits += (want >= 0).sum()
    assert hits > 100   # the cases have contacts to get right


@pytest.mark.parametrize("method", ["dense", "grid"])
def test_nearest_object_equals_all_pairs_loop(method):
    hits = ignored = 0
    for seed in CASES:
        pos, _, opos, on_floor, ignore, r = random_case(seed)
        want = brute_object(pos, opos, on_floor, r, ignore)
        got = neighbours.nearest_object(pos, opos, on_floor, r, ignore, method=method)
        for w, g, name in zip(want, got, ("any_hit", "hit", "still")):
            np.testing.assert_array_equal(g, w, err_msg=f"case {seed}: {name}")
        hits += (want[0] >= 0).sum()
        ignored += want[2].sum()
    assert hits > 100 and ignored > 20


@pytest.mark.parametrize("method", ["dense", "grid"])
def test_robot_rows_agree_with_the_full_query_and_bound_the_distance(method):
    for seed in CASES:
        pos, active, _, _, _, r = random_case(seed)
        B, N, _ = pos.shape
        full = neighbours.robot_contacts(pos[..., 0], pos[..., 1], active, r, method="dense")
        rows = active.ravel().nonzero()[0]
        other, d2min = neighbours.robot_contacts_rows(pos[..., 0], pos[..., 1], active, r, rows,
                                                      cell=2 * r, method=method)
        np.testing.assert_array_equal(other, full[rows], err_msg=f"case {seed}")
        # d2min is a lower bound of the squared distance to the nearest other active robot
        # (exact on the dense path).
        flat = pos.reshape(-1, 2)
        for q, i in enumerate(rows):
            b = i // N
            others = [b * N + j for j in range(N) if active[b, j] and b * N + j != i]
            true = min((float(((flat[i] - flat[k]) ** 2).sum()) for k in others), default=np.inf)
            assert d2min[q] <= true * (1 + 1e-12)
            if method == "dense":
                # Exact; alone in its trial, a robot's bound is the distance to a parked one.
                assert d2min[q] == pytest.approx(true, rel=1e-12) if np.isfinite(true) else d2min[q] > 1e17


def test_robot_contacts_on_coordinate_rows_equal_the_dense_query():
    """The trial loop's pairs query on (2, B*N) rows and flat masks (``robot_contacts_pairs_xy``)
    returns what ``robot_contacts`` does, ties included."""
    hits = 0
    for seed in CASES:
        pos, active, _, _, _, r = random_case(seed)
        B, N, _ = pos.shape
        want = neighbours.robot_contacts(pos[..., 0], pos[..., 1], active, r, method="dense")
        xy = np.ascontiguousarray(pos.reshape(-1, 2).T)
        got = neighbours.robot_contacts_pairs_xy(xy, active.ravel(), r, B, N)
        np.testing.assert_array_equal(got, want, err_msg=f"case {seed}")
        hits += (want >= 0).sum()
    assert hits > 100


@pytest.mark.parametrize("grid, gather", [(False, True), (False, False), (True, True)])
def test_object_query_on_coordinate_rows_equals_the_query(grid, gather, monkeypatch):
    """``query_xy`` equals ``query``, on both dense paths (one gather of both coordinates for
    small queries, two gathers for large ones)."""
    if not gather:
        monkeypatch.setattr(neighbours, "_XY_GATHER_MAX", 0)
    for seed in CASES:
        pos, _, opos, on_floor, ignore, r = random_case(seed)
        B, N, _ = pos.shape
        oc = neighbours.ObjectContacts(opos, on_floor, r, 3.0, grid=grid)
        qx, qy, qb = pos[..., 0].ravel(), pos[..., 1].ravel(), np.repeat(np.arange(B), N)
        want = oc.query(qx, qy, qb, ignore.ravel())
        got = oc.query_xy(np.stack([qx, qy]), qb, ignore.ravel())
        for w, g in zip(want, got):
            np.testing.assert_array_equal(g, w, err_msg=f"case {seed}")


def test_flat_robot_contacts_use_flat_ids():
    pos = np.array([[[0.0, 0.0], [0.05, 0.0]], [[1.0, 1.0], [1.03, 1.0]]])
    active = np.ones((2, 2), bool)
    for method in ("dense", "grid"):
        got = neighbours.robot_contacts(pos[..., 0], pos[..., 1], active, 0.1, method=method)
        np.testing.assert_array_equal(got, [1, 0, 3, 2])


@pytest.mark.parametrize("grid", [False, True])
def test_incremental_object_index_equals_a_fresh_one(grid):
    """Pick-ups and placements reported to ObjectContacts give the answers of an index built
    from scratch on the current arrays (grid: across index rebuilds too)."""
    rng = np.random.default_rng(7)
    B, M, r, half = 3, 120, 0.1, 1.0
    opos = rng.uniform(-half, half, (B, M, 2))
    on_floor = np.ones((B, M), bool)
    oc = neighbours.ObjectContacts(opos, on_floor, r, half, cell=0.15, grid=grid, rebuild=5)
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
        fresh = neighbours.ObjectContacts(opos, on_floor, r, half, cell=0.15, grid=grid)
        a = oc.query(q[:, 0], q[:, 1], qb, ign)
        f = fresh.query(q[:, 0], q[:, 1], qb, ign)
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
    oc = neighbours.ObjectContacts(opos, on_floor, 0.07, half, cell=0.2, grid=grid)
    q = rng.uniform(-half, half, (500, 2))
    qb = rng.integers(0, B, 500)
    *_, d2min = oc.query(q[:, 0], q[:, 1], qb, np.full(500, -1))
    d = opos[qb] - q[:, None, :]
    true = np.where(on_floor[qb], (d ** 2).sum(-1), np.inf).min(axis=1)
    assert (d2min <= true * (1 + 1e-12)).all()
    if not grid:
        np.testing.assert_allclose(d2min, true, rtol=1e-12)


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
        oc = neighbours.ObjectContacts(opos, on_floor, 0.1, half, cell=dist, grid=grid)
        np.testing.assert_array_equal(oc.occupied(pts[..., 0], pts[..., 1], np.arange(B), dist), want)
        for b in range(B):     # one set of points (a respawn's pool) takes its own path
            got = oc.occupied(pts[b:b + 1, :, 0], pts[b:b + 1, :, 1], np.array([b]), dist)
            np.testing.assert_array_equal(got, want[b:b + 1])


def test_pairs_within_equals_all_pairs_loop():
    rng = np.random.default_rng(5)
    a, b = rng.uniform(-3, 3, (300, 2)), rng.uniform(-3, 3, (200, 2))
    ga, gb = rng.integers(0, 3, 300), rng.integers(0, 3, 200)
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
    for grouped in (False, True):
        np.testing.assert_array_equal(neighbours.nearest_per_row(rows, cols, d2, 5, grouped), [2, -1, 4, 7, -1])
    # One candidate column a row (the unsorted shortcut), a pair given twice, and one row with two.
    for rows, cols, want in (([3, 0, 2], [1, 4, 0], [4, -1, 0, 1]), ([1, 1, 2], [3, 3, 0], [-1, 3, 0, -1]),
                             ([2, 0, 2], [3, 1, 0], [1, -1, 0, -1])):
        got = neighbours.nearest_per_row(np.array(rows), np.array(cols), np.array([0.5, 0.5, 0.5]), 4)
        np.testing.assert_array_equal(got, want)


def test_unknown_method_is_rejected():
    with pytest.raises(ValueError, match="method"):
        neighbours.nearest_robot(np.zeros((1, 2, 2)), np.ones((1, 2), bool), 0.1, method="kdtree")
