"""Contact queries: which robot or object is within touching distance of each robot.

The answer of a query is the index of the nearest eligible neighbour within ``radius`` (squared
distance ``dx*dx + dy*dy < radius**2``), or -1. Ties go to the lower index, so every path agrees
exactly: a path only decides which pairs are *candidates*; the distance of a candidate is always
computed with that formula from the original coordinates, and every pair within ``radius`` is a
candidate on every path. tests/test_neighbours.py holds each path to an all-pairs loop.

Robots: ``robot_search(B, N, radius, step_len)`` chooses the path once, from the batch shape
(``robot_path``), and returns one function ``contacts(xy, active, step, left, clear)``:

* ``pairs`` (N <= DENSE_MAX_ROBOTS, B*N*N <= ROBOT_ROWS_MIN): every pair i < j of each trial,
  every step, on the (2, B*N) coordinate rows;
* ``rows`` (N <= DENSE_MAX_ROBOTS, B*N*N > ROBOT_ROWS_MIN): only the robots whose robot
  clearance ran out, as (N, Q) distances to the robots of their trial; the exact distance to
  the nearest other robot bounds the steps before the next query;
* ``tree`` (N > DENSE_MAX_ROBOTS, B*N <= TREE_MAX_ROBOTS): candidate pairs of all active
  robots from one ``scipy.spatial.cKDTree`` of the batch (the trials side by side along x),
  every step;
* ``grid`` (N > DENSE_MAX_ROBOTS, B*N > TREE_MAX_ROBOTS): the same from a ``GridIndex`` of
  cells of side ``radius`` (``pairs_within``), every step.

Objects: ``object_contacts(opos, on_floor, radius, half, cell)`` chooses the path once, from
the objects a trial (``object_path``), and returns an ``ObjectContacts`` kept current by the loop
(``picked``, ``placed``): ``DenseObjects``, (M, Q) distances, up to DENSE_MAX_OBJECTS objects a
trial, else ``GridObjects``, a ``GridIndex`` of the floor objects kept between steps. ``pairs_within`` (initial placement) uses a ``GridIndex`` too.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

# ---------------------------------------------------------------------------------------------
# Tuning constants, each with the measurement behind it: docs/performance.md, "Neighbour
# search: one interface" (CPU time inside the contact calls of trial.run, bench models).
# Tests force each path by setting them.

# Robots a trial up to which the dense robot paths beat the tree (ms a step, dense / tree:
# N=64 B=20 0.46 / 0.63; N=128 B=1 0.22 / 0.23, B=20 1.55 / 1.19).
DENSE_MAX_ROBOTS = 64
# Robots a batch (B*N) up to which the cKDTree beats the grid (ms a step, tree / grid:
# N=1000 0.91 / 1.18; N=3000 2.22 / 2.42; N=5000 3.02 / 2.92; N=10000 5.91 / 5.30).
TREE_MAX_ROBOTS = 4000
# B*N*N above which dense robot queries go by clearance, the ``rows`` path (robot-contact s,
# pairs / rows: N=15 B=20 0.19 / 0.47; B=1000 0.73 / 0.52).
ROBOT_ROWS_MIN = 10_000
# Objects a trial up to which the dense object query beats the grid (object s, dense / grid:
# M=511 B=1 0.06 / 0.23, B=20 0.50 / 0.60; M=1023 B=1 0.12 / 0.25, B=10 0.74 / 0.52).
DENSE_MAX_OBJECTS = 512
# The object grid is rebuilt once more than this many objects were placed since it was built;
# until then they are kept in a small second index (object s at N=10000: 0.31 against 0.84
# rebuilt at every placement; any value 16-1024 the same).
GRID_REBUILD = 1024
# Not a speed knob: memory cap of a grid's table of cell starts (int64 entries, 64 MB); a
# larger grid finds its cell ranges by binary search instead.
GRID_TABLE_MAX = 1 << 23
# The object index's cell side, in step lengths beyond the reach: a larger cell bounds the
# object clearance further out (fewer queries) at the cost of more candidates; 8 or 32 instead
# of 16 were within the noise at N=10000 (docs/performance.md, "What was done").
OBJECT_CELL_STEPS = 16
# A respawn tests the first FIRST_CANDIDATES of a placement pool, the whole pool (64) only if
# those are all taken (respawn 170 -> 80 us with the round changes; alone B=20 +2 %, B=1000
# +4 %: docs/performance.md, "What was done").
FIRST_CANDIDATES = 4

# Far-away parking coordinate for robots and objects that take no part in a dense query:
# distinct per row and at least 16 m apart, so a parked row is never within reach of anything.
_PARK = 1.0e9
_PARK_GAP = 16.0


def _none_found(n: int) -> np.ndarray:
    """(n,) int64 -1: no neighbour found."""
    return np.full(n, -1, np.int64)


# ---------------------------------------------------------------------------------------------
# Resolution of candidate pairs


def nearest_per_row(rows, cols, d2, n_rows: int):
    """The nearest candidate of each row: smallest ``d2``, ties to the lowest ``cols``.

    Args:
        rows, cols, d2: (P,) candidate pairs (row, column), in any order, and their squared
            distances (a pair may be given twice).
        n_rows: number of rows.
    Returns:
        (n_rows,) int64 column of each row's nearest candidate, -1 for rows without one.
    """
    out = _none_found(n_rows)
    # Nearly always each row has one candidate column: then that is its answer. A row with
    # two different columns is caught by reading back (the last write wins).
    out[rows] = cols
    if rows.size < 2 or not np.count_nonzero(out[rows] != cols):
        return out
    o = np.lexsort((cols, d2, rows))
    r = rows[o]
    first = np.empty(r.size, bool)
    first[0] = True
    np.not_equal(r[1:], r[:-1], out=first[1:])
    out[r[first]] = cols[o[first]]
    return out


def segment_min(rows, values, n_rows: int, fill: float):
    """(n_rows,) minimum of ``values`` per row, ``fill`` where a row has none (or is larger).

    ``rows`` must be non-decreasing (candidate pairs come out of a grid query grouped by row).
    """
    out = np.full(n_rows, fill)
    if rows.size:
        start = np.empty(rows.size, bool)
        start[0] = True
        np.not_equal(rows[1:], rows[:-1], out=start[1:])
        first = start.nonzero()[0]
        mins = np.minimum.reduceat(values, first)
        r = rows[first]
        out[r] = np.minimum(out[r], mins)
    return out


def _sq(dx, dy):
    d2 = dx * dx
    d2 += dy * dy
    return d2


def _sq_(dx, dy):
    """``_sq`` computed in place in the fresh arrays dx and dy (large batches: no new arrays)."""
    dx *= dx
    dy *= dy
    dx += dy
    return dx


# ---------------------------------------------------------------------------------------------
# Grid: points sorted by (group, cell), queried by three row ranges per point


class GridIndex:
    """Points binned in square cells of side ``cell`` over [lo, hi]^2, per group (trial).

    Built once from (P, 2) points and a (P,) group id; ``candidates`` returns for query points
    every indexed point in the 3 x 3 cells around the query's cell, a superset of the indexed
    points within ``cell`` of the query. Points are sorted by key (group, cx, cy), so the three
    cells of a grid row are one contiguous range; the ranges come from a table of cell starts
    when it has at most ``GRID_TABLE_MAX`` cells, else from binary search.
    """

    def __init__(self, pts, group, lo: float, hi: float, cell: float, n_groups: int, table=None):
        """``table``: use a table of cell starts (None: if it has at most GRID_TABLE_MAX cells)."""
        self.lo, self.cell = float(lo), float(cell)
        self.n = int(math.floor((hi - lo) / cell)) + 3   # cells per side, one spare on each side
        self.n_groups = int(n_groups)
        keys = self.keys(pts, group)
        self.order = np.argsort(keys, kind="stable")
        total = self.n_groups * self.n * self.n
        if total <= GRID_TABLE_MAX if table is None else table:
            self.start = np.zeros(total + 1, np.int64)
            np.cumsum(np.bincount(keys, minlength=total), out=self.start[1:])
            self.sorted = None
        else:
            self.start = None
            self.sorted = keys[self.order]

    def cells(self, pts):
        """(P,) x and y cell numbers (int64) of points, clipped to the grid."""
        c = np.floor((pts - self.lo) / self.cell).astype(np.int64) + 1
        np.clip(c, 0, self.n - 1, out=c)
        return c[:, 0], c[:, 1]

    def keys(self, pts, group):
        cx, cy = self.cells(pts)
        return (group * self.n + cx) * self.n + cy

    def candidates(self, pts, group):
        """Candidate pairs for query points: (query row, indexed point id), both int64,
        grouped by query row (ascending)."""
        cx, cy = self.cells(pts)
        np.clip(cx, 1, self.n - 2, out=cx)
        np.clip(cy, 1, self.n - 2, out=cy)
        row0 = (group * self.n + cx) * self.n + cy - 1        # cell (cx, cy - 1)
        lo_keys = (row0[:, None] + np.array([-self.n, 0, self.n])).ravel()   # rows cx-1, cx, cx+1
        if self.start is not None:
            start, stop = self.start[lo_keys], self.start[lo_keys + 3]
        else:
            start = self.sorted.searchsorted(lo_keys, "left")
            stop = self.sorted.searchsorted(lo_keys + 3, "left")
        return _expand(start, stop - start, self.order, 3)


def _expand(start, count, order, per_row: int):
    """Pairs (query row, order[start + k]) for k < count, for ranges laid out ``per_row`` a row."""
    total = int(count.sum())
    if total == 0:
        e = np.empty(0, np.int64)
        return e, e
    rng = np.repeat(np.arange(count.size), count)
    first = np.cumsum(count) - count
    pos = np.arange(total) - first[rng] + start[rng]
    return rng // per_row, order[pos]


def pairs_within(a, b, radius: float, group_a=None, group_b=None):
    """All pairs (i, j) with ``|a_i - b_j|^2 < radius^2`` and equal groups, via a grid.

    Args:
        a: (P, 2), b: (Q, 2) points; group_a (P,), group_b (Q,) optional int group ids.
    Returns:
        (i, j, d2): int64 indices into a and b and the squared distances, in no set order.
    """
    if len(a) == 0 or len(b) == 0:
        e = np.empty(0, np.int64)
        return e, e, np.empty(0)
    ga = np.zeros(len(a), np.int64) if group_a is None else np.asarray(group_a, np.int64)
    gb = np.zeros(len(b), np.int64) if group_b is None else np.asarray(group_b, np.int64)
    lo = float(min(a.min(), b.min())) - radius
    hi = float(max(a.max(), b.max())) + radius
    grid = GridIndex(b, gb, lo, hi, radius, int(max(ga.max(), gb.max())) + 1)
    i, j = grid.candidates(a, ga)
    d2 = _sq(a[i, 0] - b[j, 0], a[i, 1] - b[j, 1])
    keep = d2 < radius * radius
    return i[keep], j[keep], d2[keep]


# ---------------------------------------------------------------------------------------------
# Robots: one factory, the path chosen once per batch shape


def robot_path(B: int, N: int) -> str:
    """The path ``robot_search`` uses for B trials of N robots: "pairs", "rows", "tree" or "grid"."""
    if N > DENSE_MAX_ROBOTS:
        return "tree" if B * N <= TREE_MAX_ROBOTS else "grid"
    return "rows" if B * N * N > ROBOT_ROWS_MIN else "pairs"


def robot_search(B: int, N: int, radius: float, step_len):
    """``contacts(xy, active, step, left, clear) -> other``: (K,) the row of the nearest other
    active robot of the same trial within ``radius``, -1 none (resting robots neither see nor
    are seen; docs/model.md sec. 2, phase 2). The path is chosen here, once (``robot_path``;
    the module docstring); every path gives the same answer.

    Args:
        B, N: trials and robots a trial (rows K = B*N, robot n of trial b is row b*N + n).
        radius: reach of a robot contact.
        step_len: (K,) metres a robot moves per step (bounds how fast a pair closes in).
    The returned function's arguments: xy (2, K) positions; active (K,) bool; step the step
    number; left: rows that just left the nest; clear: (K,) the robot clearance, the last step
    up to which no other active robot can be in reach (read and updated on the ``rows`` path
    only: there only robots whose clearance ran out are queried; a robot that just left the
    nest is new to the others, so it and the robots that could reach it query at once).
    """
    path = robot_path(B, N)
    if path == "pairs":
        return lambda xy, active, step, left, clear: _pairs_contacts(xy, active, radius, B, N)
    if path == "tree":
        return lambda xy, active, step, left, clear: _tree_contacts(xy, active, radius, B, N)
    if path == "grid":
        return lambda xy, active, step, left, clear: _grid_contacts(xy, active, radius, B, N)
    rate = (1 - 1e-9) / step_len / 2              # steps per metre of a pair's closing speed
    offset = radius * rate + 1

    def contacts(xy, active, step, left, clear):
        x, y = xy[0], xy[1]
        if left.size:
            rows = (left // N)[:, None] * N + np.arange(N)
            reach = radius + (clear[rows] - step + 1) * 2 * step_len[rows]
            dx, dy = x[rows] - x[left][:, None], y[rows] - y[left][:, None]
            clear[left] = -np.inf
            clear[rows[dx * dx + dy * dy < reach * reach]] = -np.inf
        rq = (active & (clear < step)).nonzero()[0]
        o, d2min = _rows_contacts(xy, active, radius, rq, B, N)
        other = _none_found(B * N)
        other[rq] = o
        # Steps in which no other robot can come within reach, less one for safety.
        free = np.floor(np.sqrt(d2min) * rate[rq] - offset[rq])
        free += step
        clear[rq] = free
        return other

    return contacts


@lru_cache(maxsize=8)
def _parking(n: int):
    p = _PARK + _PARK_GAP * np.arange(n, dtype=float)
    p.setflags(write=False)
    return p


@lru_cache(maxsize=8)
def _trial_pairs(B: int, N: int):
    """(P,) flat ids (i, j), i < j, of every pair of robots of the same trial, P = B*N*(N-1)/2."""
    iu, ju = np.triu_indices(N, 1)
    off = (np.arange(B, dtype=np.int64) * N)[:, None]
    i, j = (off + iu).ravel(), (off + ju).ravel()
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def _symmetric_nearest(i, j, d2, n: int):
    """``nearest_per_row`` of pairs (i, j) with i < j, each standing for both directions (a
    distance is symmetric bit for bit: (-d)*(-d) == d*d)."""
    return nearest_per_row(np.concatenate([i, j]), np.concatenate([j, i]), np.concatenate([d2, d2]), n)


def _pairs_contacts(xy, active, radius: float, B: int, N: int):
    """``pairs`` path: every pair i < j of each trial; inactive robots are parked far apart."""
    xm = np.where(active, xy, _parking(B * N))
    i, j = _trial_pairs(B, N)
    d = xm.take(i, axis=1)
    d -= xm.take(j, axis=1)
    d *= d
    d2 = d[0]
    d2 += d[1]                                     # dx*dx + dy*dy, as ``_sq``
    k = (d2 < radius * radius).nonzero()[0]
    if k.size == 0:
        return _none_found(B * N)
    return _symmetric_nearest(i[k], j[k], d2[k], B * N)


def _rows_contacts(xy, active, radius: float, rows, B: int, N: int):
    """``rows`` path: the query robots ``rows`` (ascending active rows) against every robot of
    their trial, as (N, Q) distances.

    Returns:
        other: (Q,) row of the nearest other active robot within ``radius``, -1 none;
        d2min: (Q,) squared distance to the nearest other active robot (exact; > 1e17 when the
            robot is the only active one of its trial: the distance to a parked one).
    """
    if rows.size == 0:
        return np.empty(0, np.int64), np.empty(0)
    park = _parking(B * N).reshape(B, N)
    xm = np.where(active.reshape(B, N), xy[0].reshape(B, N), park).T          # (N, B)
    ym = np.where(active.reshape(B, N), xy[1].reshape(B, N), park).T
    qb = rows // N
    dx, dy = xm.take(qb, axis=1), ym.take(qb, axis=1)
    dx -= xy[0, rows]
    dy -= xy[1, rows]
    d2 = _sq_(dx, dy)                                                            # (N, Q)
    d2[rows - qb * N, np.arange(rows.size)] = np.inf
    d2min = d2.min(axis=0)
    k = (d2 < radius * radius).ravel().nonzero()[0]
    Q = rows.size
    other = nearest_per_row(k % Q, k // Q, d2.ravel()[k], Q)
    hit = other >= 0
    other[hit] += qb[hit] * N
    return other, d2min


def _tree_contacts(xy, active, radius: float, B: int, N: int):
    """``tree`` path: candidate pairs of the active robots from one cKDTree of the batch.

    Trial b is shifted by b * gap along x, gap = 2 (max |x| + radius), so robots of two
    trials are at least 2 radius apart in the tree. The tree is asked for pairs a little
    beyond ``radius`` (its own arithmetic, on shifted coordinates, may round a pair at the edge
    either way); every candidate's distance is then computed from the original coordinates.
    Robots with a non-finite position take no part (as on the dense paths; the trial loop
    reports them).
    """
    out = _none_found(B * N)
    ids = (active & np.isfinite(xy).all(axis=0)).nonzero()[0]
    if ids.size < 2:
        return out
    x, y = xy[0].take(ids), xy[1].take(ids)
    tx = x
    if B > 1:
        tx = x + (ids // N) * (2 * (float(np.abs(x).max()) + radius))
    ask = radius * (1 + 1e-9) + 1e-12 * (float(np.abs(tx).max()) + float(np.abs(y).max()))
    # Imported here: only batches of hundreds of robots take this path, and scipy.spatial costs
    # every process that imports forage about 0.25 s (docs/performance.md, "Fixed costs").
    from scipy.spatial import cKDTree

    # The sliding-midpoint build: the whole call 5.9 against 6.8 ms a step with the default
    # (median) build at N=10000, 0.91 against 1.00 at N=1000 (docs/performance.md).
    tree = cKDTree(np.stack([tx, y], axis=1), balanced_tree=False, compact_nodes=False)
    p = tree.query_pairs(ask, output_type="ndarray")
    i, j = p[:, 0], p[:, 1]
    dx, dy = x.take(i), y.take(i)
    dx -= x.take(j)
    dy -= y.take(j)
    d2 = _sq_(dx, dy)
    k = (d2 < radius * radius).nonzero()[0]
    near = _symmetric_nearest(i[k], j[k], d2[k], ids.size)
    hit = near >= 0
    out[ids[hit]] = ids[near[hit]]
    return out


def _grid_contacts(xy, active, radius: float, B: int, N: int):
    """``grid`` path: candidate pairs of the active robots from ``pairs_within`` (trials as
    groups); robots with a non-finite position take no part (as on the tree path)."""
    out = _none_found(B * N)
    ids = (active & np.isfinite(xy).all(axis=0)).nonzero()[0]
    if ids.size < 2:
        return out
    pts = np.stack([xy[0].take(ids), xy[1].take(ids)], axis=1)
    trial = ids // N
    i, j, d2 = pairs_within(pts, pts, radius, trial, trial)
    other = i != j
    near = nearest_per_row(i[other], j[other], d2[other], ids.size)
    hit = near >= 0
    out[ids[hit]] = ids[near[hit]]
    return out


# ---------------------------------------------------------------------------------------------
# Objects


def object_path(M: int) -> str:
    """The path ``object_contacts`` uses for M objects a trial: "dense" or "grid"."""
    return "grid" if M > DENSE_MAX_OBJECTS else "dense"


def object_contacts(opos, on_floor, radius: float, half: float, cell: float = 0.0,
                    grid=None, rebuild: int = None) -> "ObjectContacts":
    """The contact index of the floor objects: a ``DenseObjects`` or a ``GridObjects``, chosen
    here, once (``object_path``); both answer every query the same.

    Args:
        opos: (B, M, 2) object positions; on_floor: (B, M) bool (both copied).
        radius: reach of a contact; half: the points lie in [-half, half]^2.
        cell: grid cell side (>= radius); a larger cell makes ``d2min`` informative further
            out (the lower bound a query returns when nothing is near).
        grid: force the grid (True) or dense (False) path; None chooses by M.
        rebuild: grid path: placements after which the index is rebuilt (GRID_REBUILD).
    """
    use_grid = object_path(on_floor.shape[1]) == "grid" if grid is None else bool(grid)
    if use_grid:
        return GridObjects(opos, on_floor, radius, half, cell, rebuild)
    return DenseObjects(opos, on_floor, radius, half, cell)


class ObjectContacts:
    """The nearest floor object of query robots; see ``query``. Built by ``object_contacts``.

    Holds its own copy of the object coordinates, kept current by the trial loop: ``picked``
    after a pick-up, ``placed`` after a respawn. ``DenseObjects`` and ``GridObjects`` are the
    two ways of answering.
    """

    def __init__(self, opos, on_floor, radius: float, half: float, cell: float = 0.0):
        self.B, self.M = on_floor.shape
        self.radius, self.r2 = float(radius), float(radius) ** 2
        self.cell = max(float(cell), self.radius)
        self.half = float(half)
        self.x = np.array(opos[..., 0], float).reshape(-1)     # (B*M,) object b*M + j
        self.y = np.array(opos[..., 1], float).reshape(-1)
        self.floor = np.array(on_floor, bool).reshape(-1)

    def picked(self, b, j):
        """Objects j of trials b (arrays of equal length) were taken off the floor."""
        raise NotImplementedError

    def placed(self, b, j, x, y):
        """Objects j of trials b (arrays of equal length) are back on the floor at (x, y)."""
        raise NotImplementedError

    def query(self, qx, qy, qb, ignore):
        """Contacts of Q query robots.

        Args:
            qx, qy: (Q,) positions; qb: (Q,) int64 trial of each; ignore: (Q,) local object
                index each robot disregards (-1 none).
        Returns:
            any_hit: (Q,) int64 local index of the nearest floor object in reach, -1 none;
            hit: (Q,) the same disregarding ``ignore``;
            still: (Q,) bool, the ignored object is in reach;
            d2min: (Q,) a lower bound of the squared distance to the nearest floor object.
        """
        raise NotImplementedError

    def query_xy(self, qxy, qb, ignore):
        """``query`` for query positions as (2, Q) coordinate rows."""
        raise NotImplementedError

    def occupied(self, px, py, b, dist: float):
        """(R, K) bool: a floor object of trial b[r] lies within ``dist`` (<= cell) of each point.

        Args:
            px, py: (R, K) points; b: (R,) int trial of each row of points.
        """
        raise NotImplementedError

    def occupied_at(self, x: float, y: float, b: int, dist: float) -> bool:
        """``occupied`` for one point (x, y) of trial b (a respawn's first candidate)."""
        raise NotImplementedError


class DenseObjects(ObjectContacts):
    """Objects as (M, B) coordinate arrays, an object off the floor parked far away: every query
    takes the (M, Q) distances to the objects of its trials."""

    def __init__(self, opos, on_floor, radius: float, half: float, cell: float = 0.0):
        super().__init__(opos, on_floor, radius, half, cell)
        park = _PARK + _PARK_GAP * np.arange(self.B * self.M, dtype=float).reshape(self.B, self.M)
        self._park = park.T.copy()
        on = self.floor.reshape(self.B, self.M)
        self._xT = np.where(on, self.x.reshape(self.B, self.M), park).T.copy()     # (M, B)
        self._yT = np.where(on, self.y.reshape(self.B, self.M), park).T.copy()

    def picked(self, b, j):
        self.floor[b * self.M + j] = False
        self._xT[j, b] = self._park[j, b]
        self._yT[j, b] = self._park[j, b]

    def placed(self, b, j, x, y):
        g = b * self.M + j
        self.x[g], self.y[g], self.floor[g] = x, y, True
        self._xT[j, b], self._yT[j, b] = x, y

    def query(self, qx, qy, qb, ignore):
        return self.query_xy(np.stack([qx, qy]), qb, ignore)

    def query_xy(self, qxy, qb, ignore):
        """The nearest object of a query with one in reach is the first (lowest index) object at
        its minimum distance, so no candidate pairs are sorted."""
        Q = qb.size
        d2, d2min = self._dist(qxy, qb)
        any_hit = _none_found(Q)
        hq = (d2min < self.r2).nonzero()[0]
        if hq.size:
            any_hit[hq] = (d2[:, hq] == d2min[hq]).argmax(axis=0)
        still = np.zeros(Q, bool)
        ig = (ignore >= 0).nonzero()[0]
        if ig.size == 0:
            return any_hit, any_hit, still, d2min
        still[ig] = d2[ignore[ig], ig] < self.r2
        s = still.nonzero()[0]
        if s.size == 0:
            return any_hit, any_hit, still, d2min
        # The robots still touching their ignored object: the nearest other object in reach.
        d = d2[:, s]
        d[ignore[s], np.arange(s.size)] = np.inf
        m = d.min(axis=0)
        hit = any_hit.copy()
        hit[s] = np.where(m < self.r2, (d == m).argmax(axis=0), -1)
        return any_hit, hit, still, d2min

    def occupied(self, px, py, b, dist: float):
        R, K = px.shape
        if R == 1:   # one point set (a respawn): outer differences, no 3-D broadcasting
            d2 = _sq(np.subtract.outer(self._xT[:, b[0]], px[0]), np.subtract.outer(self._yT[:, b[0]], py[0]))
            return (d2 < dist * dist).any(axis=0)[None]
        # (M, R*K): each trial's object column repeated for its K points (contiguous rows).
        d2 = _sq(self._xT.take(b, axis=1).repeat(K, axis=1) - px.ravel(),
                 self._yT.take(b, axis=1).repeat(K, axis=1) - py.ravel())
        return (d2 < dist * dist).any(axis=0).reshape(R, K)

    def occupied_at(self, x: float, y: float, b: int, dist: float) -> bool:
        d2 = _sq_(self._xT[:, b] - x, self._yT[:, b] - y)
        return np.count_nonzero(d2 < dist * dist) > 0

    def _dist(self, qxy, qb):
        """(M, Q) squared distances of the query points (2, Q) to the objects of their trials,
        and their minimum over the objects (inf without objects)."""
        dx, dy = self._xT.take(qb, axis=1), self._yT.take(qb, axis=1)
        dx -= qxy[0]
        dy -= qxy[1]
        d2 = _sq_(dx, dy)
        return d2, (d2.min(axis=0) if self.M else np.full(qb.size, np.inf))


class GridObjects(ObjectContacts):
    """Objects change cells only at respawns, so one ``GridIndex`` of the object cells serves
    many steps, plus a short index of the objects placed since it was built; it is rebuilt when
    more than ``rebuild`` objects were placed since."""

    def __init__(self, opos, on_floor, radius: float, half: float, cell: float = 0.0, rebuild: int = None):
        super().__init__(opos, on_floor, radius, half, cell)
        self.rebuild = GRID_REBUILD if rebuild is None else rebuild
        self._index = None
        self._placed: list = []
        self._extra = None     # index of the objects placed since ``_index`` was built

    def picked(self, b, j):
        self.floor[b * self.M + j] = False

    def placed(self, b, j, x, y):
        g = b * self.M + j
        self.x[g], self.y[g], self.floor[g] = x, y, True
        self._placed.extend(np.atleast_1d(g).tolist())
        self._extra = None

    def query(self, qx, qy, qb, ignore):
        Q = qx.size
        rows, cols, d2, d2min = self._pairs_grid(qx, qy, qb)
        any_hit = nearest_per_row(rows, cols, d2, Q)
        ign = cols == ignore.take(rows)
        if np.count_nonzero(ign):
            still = np.zeros(Q, bool)
            still[rows[ign]] = True
            keep = ~ign
            hit = nearest_per_row(rows[keep], cols[keep], d2[keep], Q)
        else:
            still, hit = np.zeros(Q, bool), any_hit
        return any_hit, hit, still, d2min

    def query_xy(self, qxy, qb, ignore):
        return self.query(qxy[0], qxy[1], qb, ignore)

    def occupied(self, px, py, b, dist: float):
        R, K = px.shape
        assert dist <= self.cell
        qx, qy = px.reshape(-1), py.reshape(-1)
        parts = self._candidates(np.stack([qx, qy], axis=1), np.repeat(b, K))
        q, g = (np.concatenate(v) for v in zip(*parts))
        near = _sq(self.x[g] - qx[q], self.y[g] - qy[q]) < dist * dist
        out = np.zeros(R * K, bool)
        out[q[near]] = True
        return out.reshape(R, K)

    def occupied_at(self, x: float, y: float, b: int, dist: float) -> bool:
        return bool(self.occupied(np.array([[x]]), np.array([[y]]), np.array([b]), dist)[0, 0])

    def _grid_index(self):
        if self._index is None or len(self._placed) > self.rebuild:
            group = np.arange(self.B * self.M) // max(self.M, 1)
            pts = np.stack([self.x, self.y], axis=1)
            self._index = GridIndex(pts, group, -self.half, self.half, self.cell, self.B)
            self._placed, self._extra = [], None
        return self._index

    def _candidates(self, pts, group):
        """Candidate pairs (query row, flat object) on the floor, as a list of parts each grouped
        by query row: the main index, and the objects placed since it was built."""
        q, g = self._grid_index().candidates(pts, group)
        parts = [(q, g)]
        if self._placed:
            if self._extra is None:
                placed = np.array(self._placed, np.int64)
                self._extra = (placed, GridIndex(np.stack([self.x[placed], self.y[placed]], axis=1),
                                                 placed // self.M, -self.half, self.half, self.cell,
                                                 self.B, table=False))
            placed, extra = self._extra
            qq, k = extra.candidates(pts, group)
            parts.append((qq, placed[k]))
        out = []
        for q, g in parts:
            on = self.floor[g]
            out.append((q[on], g[on]))
        return out

    def _pairs_grid(self, qx, qy, qb):
        # An object outside the 3 x 3 block of cells around a query is at least one cell away.
        d2min = np.full(qx.size, self.cell * self.cell)
        rows, cols, dist = [], [], []
        for q, g in self._candidates(np.stack([qx, qy], axis=1), qb):
            d2 = _sq(self.x[g] - qx[q], self.y[g] - qy[q])
            d2min = np.minimum(d2min, segment_min(q, d2, qx.size, np.inf))
            close = d2 < self.r2
            rows.append(q[close]); cols.append(g[close]); dist.append(d2[close])
        q, g = np.concatenate(rows), np.concatenate(cols)
        return q, g - qb[q] * self.M, np.concatenate(dist), d2min
