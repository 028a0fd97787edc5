"""Contact queries: which robot or object is within touching distance of each robot.

The answer of a query is the index of the nearest eligible neighbour within ``radius`` (squared
distance ``dx*dx + dy*dy < radius**2``), or -1. Ties go to the lower index, so every path agrees
exactly: a path only decides which pairs are *candidates*; the distance of a candidate is always
computed with the same formula, and every pair within ``radius`` is a candidate on every path.

Two paths:

* dense: all pairs of a trial, laid out with the neighbour axis first, (N, B, N) for robots and
  (M, Q) for objects, so that the elementwise work runs over long contiguous rows (numpy
  reductions over a short trailing axis cost ~10 ns per element, elementwise ops ~0.5 ns);
* grid: a uniform grid of square cells of side >= ``radius``, points sorted by (trial, cell);
  a query point scans the three rows of three cells around its own cell (``GridIndex``).

``nearest_robot`` / ``nearest_object`` choose the path from the trial size
(``DENSE_MAX_ROBOTS``, ``DENSE_MAX_OBJECTS``, measured in docs/performance.md); the trial loop
uses the row-level functions below and keeps a ``GridIndex`` of the objects between steps.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

# Above these per-trial sizes the grid is cheaper than the dense path (docs/performance.md).
DENSE_MAX_ROBOTS = 64
DENSE_MAX_OBJECTS = 512
# The object grid is rebuilt once this many objects were placed since it was built (they
# are kept in a small second index until then).
GRID_REBUILD = 1024
# Far-away parking coordinate for robots that take no part in a robot query: distinct per
# robot and at least 16 m apart, so parked robots are never within reach of anything.
_PARK = 1.0e9
_PARK_GAP = 16.0
# Dense object queries of up to this many (object, robot) pairs gather both coordinates at once.
_XY_GATHER_MAX = 1 << 14


_MINUS_ONES = [np.full(1024, -1, np.int64)]


def _none_found(n: int) -> np.ndarray:
    """(n,) int64 filled with -1, a new array (a copy of a slice of a kept one: at small n a
    third of the cost of ``np.full``)."""
    if n > _MINUS_ONES[0].size:
        _MINUS_ONES[0] = np.full(2 * n, -1, np.int64)
    return _MINUS_ONES[0][:n].copy()


# ---------------------------------------------------------------------------------------------
# Resolution of candidate pairs


def nearest_per_row(rows, cols, d2, n_rows: int, grouped: bool = False):
    """The nearest candidate of each row: smallest ``d2``, ties to the lowest ``cols``.

    Args:
        rows, cols, d2: (P,) candidate pairs (row, column) and their squared distances.
        n_rows: number of rows.
        grouped: the pairs of a row are adjacent (e.g. from ``nonzero`` of a row-major mask or
            a grid query); then only rows with several candidates are sorted.
    Returns:
        (n_rows,) int64 column of each row's nearest candidate, -1 for rows without one.
    """
    out = _none_found(n_rows)
    if rows.size < 2:
        out[rows] = cols
        return out
    if grouped:
        dup = np.zeros(rows.size, bool)
        same = rows[1:] == rows[:-1]
        dup[1:] = same
        dup[:-1] |= same
        if not np.count_nonzero(dup):
            out[rows] = cols
            return out
        single = ~dup
        out[rows[single]] = cols[single]
        rows, cols, d2 = rows[dup], cols[dup], d2[dup]
    else:
        # Nearly always each row has one candidate column: then that is its answer. A row
        # with two different columns is caught by reading back (the last write wins).
        out[rows] = cols
        if not np.count_nonzero(out[rows] != cols):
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
    when it is small enough (``TABLE_MAX`` cells), else from binary search.
    """

    TABLE_MAX = 1 << 23

    def __init__(self, pts, group, lo: float, hi: float, cell: float, n_groups: int, table=None):
        """``table``: use a table of cell starts (None: if it has at most TABLE_MAX cells)."""
        self.lo, self.cell = float(lo), float(cell)
        self.n = int(math.floor((hi - lo) / cell)) + 3   # cells per side, one spare on each side
        self.n_groups = int(n_groups)
        keys = self.keys(pts, group)
        self.order = np.argsort(keys, kind="stable")
        total = self.n_groups * self.n * self.n
        if total <= self.TABLE_MAX if table is None else table:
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
        """Candidate pairs for query points: (query row, indexed point id), both int64."""
        cx, cy = self.cells(pts)
        np.clip(cx, 1, self.n - 2, out=cx)
        np.clip(cy, 1, self.n - 2, out=cy)
        row0 = (group * self.n + cx) * self.n + cy - 1        # cell (cx, cy - 1)
        lo_keys = (row0[:, None] + np.array([-self.n, 0, self.n])).ravel()   # rows cx-1, cx, cx+1
        if self.start is not None:
            start, stop = self.start[lo_keys], self.start[lo_keys + 3]
        else:
            start = np.searchsorted(self.sorted, lo_keys, "left")
            stop = np.searchsorted(self.sorted, lo_keys + 3, "left")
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
# Robots


@lru_cache(maxsize=8)
def _parking(n: int):
    p = _PARK + _PARK_GAP * np.arange(n, dtype=float)
    p.setflags(write=False)
    return p


@lru_cache(maxsize=8)
def _self_pairs(n: int):
    """(n, n) zeros with inf on the diagonal: added to distances, it removes each robot itself."""
    d = np.zeros((n, n))
    np.fill_diagonal(d, np.inf)
    d.setflags(write=False)
    return d


def _grid(method: str, n: int, dense_max: int) -> bool:
    if method not in ("auto", "dense", "grid"):
        raise ValueError(f"method must be 'auto', 'dense' or 'grid', not {method!r}")
    return method == "grid" or (method == "auto" and n > dense_max)


def robot_contacts(x, y, active, radius: float, method: str = "auto"):
    """Nearest other active robot within ``radius``, for a batch of trials (flat robot ids).

    Args:
        x, y: (B, N) positions; active: (B, N) bool (resting robots neither see nor are seen).
        method: "auto" (dense up to ``DENSE_MAX_ROBOTS`` robots a trial), "dense" or "grid".
    Returns:
        (B*N,) int64 flat id ``b*N + j`` of the neighbour of each robot, -1 when none (or when
        the robot itself is inactive).
    """
    if _grid(method, x.shape[1], DENSE_MAX_ROBOTS):
        return _robot_contacts_grid(x, y, active, radius)
    return _robot_contacts_dense(x, y, active, radius)


# The dense robot query over the pairs i < j of each trial (half the work, no broadcasting over a
# short trailing axis) up to this many pairs; the (B, N, N) layout beyond.
PAIRS_MAX = 1 << 16


@lru_cache(maxsize=8)
def _trial_pairs(B: int, N: int):
    """(P,) flat ids (i, j), i < j, of every pair of robots of the same trial, P = B*N*(N-1)/2."""
    iu, ju = np.triu_indices(N, 1)
    off = (np.arange(B, dtype=np.int64) * N)[:, None]
    i, j = (off + iu).ravel(), (off + ju).ravel()
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def _robot_contacts_dense(x, y, active, radius):
    B, N = x.shape
    if B * N * (N - 1) // 2 <= PAIRS_MAX:
        return _robot_contacts_pairs(x, y, active, radius)
    # Inactive robots are parked far apart, so no pair with one of them is within reach.
    park = _parking(B * N).reshape(B, N)
    xm = np.where(active, x, park)
    ym = np.where(active, y, park)
    d2 = _sq(xm[:, :, None] - xm[:, None, :], ym[:, :, None] - ym[:, None, :])   # (B, N_i, N_j)
    d2 += _self_pairs(N)
    # Flat nonzero: several times cheaper than nonzero of a 3-D mask.
    k = (d2 < radius * radius).ravel().nonzero()[0]
    if k.size == 0:
        return _none_found(B * N)
    row = k // N                                   # b*N + i, ascending
    col = k // (N * N) * N + k % N                 # b*N + j
    return nearest_per_row(row, col, d2.ravel()[k], B * N, grouped=True)


def _robot_contacts_pairs(x, y, active, radius):
    """The dense path over pairs i < j: a distance is symmetric bit for bit ((-d)*(-d) == d*d)."""
    B, N = x.shape
    park = _parking(B * N)
    act = active.ravel()
    xm = np.where(act, x.ravel(), park)
    ym = np.where(act, y.ravel(), park)
    i, j = _trial_pairs(B, N)
    dx = xm.take(i)
    dx -= xm.take(j)
    dy = ym.take(i)
    dy -= ym.take(j)
    _sq_(dx, dy)                                   # d2, in dx
    k = (dx < radius * radius).nonzero()[0]
    if k.size == 0:
        return _none_found(B * N)
    a, b, d2 = i[k], j[k], dx[k]
    return nearest_per_row(np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([d2, d2]), B * N)


def robot_contacts_pairs_xy(xy, active, radius: float, B: int, N: int):
    """``robot_contacts`` on the dense pairs path (B*N*(N-1)/2 <= ``PAIRS_MAX``, N <=
    ``DENSE_MAX_ROBOTS``) for positions as (2, B*N) coordinate rows and a flat ``active``: both
    coordinates in each call, the same arithmetic as ``_robot_contacts_pairs``."""
    xm = np.where(active, xy, _parking(B * N))
    i, j = _trial_pairs(B, N)
    d = xm.take(i, axis=1)
    d -= xm.take(j, axis=1)
    d *= d
    d2 = d[0]
    d2 += d[1]
    k = (d2 < radius * radius).nonzero()[0]
    if k.size == 0:
        return _none_found(B * N)
    a, b, d2 = i[k], j[k], d2[k]
    return nearest_per_row(np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([d2, d2]), B * N)


class RobotIndex:
    """The active robots of a batch on a grid, for the queries of one step (grid path)."""

    def __init__(self, x, y, active, cell: float):
        """x, y: (B, N) positions; active: (B, N) bool; cell: grid cell side."""
        B, N = x.shape
        self.N, self.cell = N, float(cell)
        self.x, self.y = x.reshape(-1), y.reshape(-1)
        self.ids = active.reshape(-1).nonzero()[0]
        pts = np.stack([self.x[self.ids], self.y[self.ids]], axis=1)
        self.half = float(np.abs(pts).max(initial=0.0)) + 2 * self.cell
        self.grid = GridIndex(pts, self.ids // N, -self.half, self.half, self.cell, B)

    def near(self, rows, dist: float):
        """Flat ids of the active robots within ``dist`` (<= cell) of the robots ``rows``."""
        if rows.size == 0 or self.ids.size == 0:
            return np.empty(0, np.int64)
        q, k = self.grid.candidates(np.stack([self.x[rows], self.y[rows]], axis=1), rows // self.N)
        k = self.ids[k]
        d2 = _sq(self.x[k] - self.x[rows[q]], self.y[k] - self.y[rows[q]])
        return k[d2 < dist * dist]

    def contacts(self, rows, radius: float):
        """(other, d2min) of the active robots ``rows``, as ``robot_contacts_rows``."""
        if rows.size == 0:
            return np.empty(0, np.int64), np.empty(0)
        qx, qy = self.x[rows], self.y[rows]
        q, k = self.grid.candidates(np.stack([qx, qy], axis=1), rows // self.N)
        k = self.ids[k]
        keep = k != rows[q]
        q, k = q[keep], k[keep]
        d2 = _sq(self.x[k] - qx[q], self.y[k] - qy[q])
        # A robot outside the 3 x 3 block of cells around a query is at least one cell away.
        d2min = segment_min(q, d2, rows.size, self.cell * self.cell)
        close = d2 < radius * radius
        return nearest_per_row(q[close], k[close], d2[close], rows.size, grouped=True), d2min


def robot_contacts_rows(x, y, active, radius: float, rows, cell: float = 0.0, method: str = "auto"):
    """``robot_contacts`` for the query robots ``rows`` only, and a bound on their clearance.

    Args:
        x, y: (B, N) positions; active: (B, N) bool; rows: (Q,) ascending flat ids of active
            robots to answer for.
        cell: grid cell side (>= radius, grid path): the bound reaches at least that far.
    Returns:
        other: (Q,) flat id of the nearest other active robot within ``radius``, -1 none;
        d2min: (Q,) lower bound of the squared distance to the nearest other active robot
            (dense path: exact, or > 1e17 when there is no other active robot in the trial).
    """
    B, N = x.shape
    if rows.size == 0:
        return np.empty(0, np.int64), np.empty(0)
    if _grid(method, N, DENSE_MAX_ROBOTS):
        return RobotIndex(x, y, active, max(cell, radius)).contacts(rows, radius)
    park = _parking(B * N).reshape(B, N)
    xm = np.where(active, x, park).T          # (N, B)
    ym = np.where(active, y, park).T
    qb = rows // N
    dx, dy = xm.take(qb, axis=1), ym.take(qb, axis=1)
    dx -= x.ravel()[rows]
    dy -= y.ravel()[rows]
    d2 = _sq_(dx, dy)                                                            # (N, Q)
    d2[rows - qb * N, np.arange(rows.size)] = np.inf
    d2min = d2.min(axis=0)
    k = (d2 < radius * radius).ravel().nonzero()[0]
    Q = rows.size
    other = nearest_per_row(k % Q, k // Q, d2.ravel()[k], Q)
    hit = other >= 0
    other[hit] += qb[hit] * N
    return other, d2min


def _robot_contacts_grid(x, y, active, radius):
    B, N = x.shape
    ids = active.ravel().nonzero()[0]
    out = np.full(B * N, -1, np.int64)
    if ids.size < 2:
        return out
    pts = np.stack([x.ravel()[ids], y.ravel()[ids]], axis=1)
    i, j, d2 = pairs_within(pts, pts, radius, ids // N, ids // N)
    keep = i != j
    near = nearest_per_row(i[keep], j[keep], d2[keep], ids.size)
    hit = near >= 0
    out[ids[hit]] = ids[near[hit]]
    return out


def nearest_robot(pos, active, radius, method: str = "auto"):
    """Nearest other active robot within ``radius`` of each robot.

    Args:
        pos: (B, N, 2) positions; active: (B, N) bool (resting robots neither see nor are seen).
        method: "auto", "dense" or "grid" (same answer; see the module docstring).
    Returns:
        (B, N) int index of the neighbour, -1 when none (or when the robot itself is inactive).
    """
    pos = np.asarray(pos, float)
    B, N, _ = pos.shape
    flat = robot_contacts(pos[..., 0], pos[..., 1], np.asarray(active, bool), radius, method)
    return np.where(flat >= 0, flat % max(N, 1), -1).reshape(B, N)


# ---------------------------------------------------------------------------------------------
# Objects


class ObjectContacts:
    """The nearest floor object of query robots, dense or on a grid; see ``query``.

    Holds its own copy of the object coordinates, kept current by the trial loop: ``picked``
    after a pick-up, ``placed`` after a respawn. Dense path: objects as (M, B) arrays, an object
    off the floor parked far away. Grid path: objects change cells only at respawns, so one
    ``GridIndex`` of the object cells serves many steps, plus a short list of the objects placed
    since it was built; it is rebuilt when that list grows past ``rebuild`` entries.
    """

    def __init__(self, opos, on_floor, radius: float, half: float, cell: float = 0.0,
                 grid=None, rebuild: int = None):
        """
        Args:
            opos: (B, M, 2) object positions; on_floor: (B, M) bool (both copied).
            radius: reach of a contact; half: the points lie in [-half, half]^2.
            cell: grid cell side (>= radius); a larger cell makes ``d2min`` informative further
                out (the lower bound a query returns when nothing is near).
            grid: force the grid (True) or dense (False) path; None chooses by M.
        """
        self.B, self.M = on_floor.shape
        self.radius, self.r2 = float(radius), float(radius) ** 2
        self.cell = max(float(cell), self.radius)
        self.half = float(half)
        self.grid = self.M > DENSE_MAX_OBJECTS if grid is None else bool(grid)
        self.rebuild = GRID_REBUILD if rebuild is None else rebuild
        self.x = np.array(opos[..., 0], float).reshape(-1)     # (B*M,) object b*M + j
        self.y = np.array(opos[..., 1], float).reshape(-1)
        self.floor = np.array(on_floor, bool).reshape(-1)
        if not self.grid:
            park = _PARK + _PARK_GAP * np.arange(self.B * self.M, dtype=float).reshape(self.B, self.M)
            self._park = park.T.copy()
            on = self.floor.reshape(self.B, self.M)
            # (2, M, B): both coordinates in one array (one call gathers both), _xT, _yT its rows.
            self._xyT = np.stack([np.where(on, self.x.reshape(self.B, self.M), park).T,
                                  np.where(on, self.y.reshape(self.B, self.M), park).T])
            self._xT, self._yT = self._xyT[0], self._xyT[1]
        self._index = None
        self._placed: list = []
        self._extra = None     # index of the objects placed since ``_index`` was built

    def picked(self, b, j):
        """Objects j of trials b (arrays of equal length) were taken off the floor."""
        self.floor[b * self.M + j] = False
        if not self.grid:
            self._xT[j, b] = self._park[j, b]
            self._yT[j, b] = self._park[j, b]

    def placed(self, b, j, x, y):
        """Objects j of trials b (arrays of equal length) are back on the floor at (x, y)."""
        g = b * self.M + j
        self.x[g], self.y[g], self.floor[g] = x, y, True
        if self.grid:
            self._placed.extend(np.atleast_1d(g).tolist())
            self._extra = None
        else:
            self._xT[j, b], self._yT[j, b] = x, y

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
        Q = qx.size
        if not self.grid:
            return self._query_dense(np.stack([qx, qy]), qb, ignore)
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

    def occupied(self, px, py, b, dist: float):
        """(R, K) bool: a floor object of trial b[r] lies within ``dist`` (<= cell) of each point.

        Args:
            px, py: (R, K) points; b: (R,) int trial of each row of points.
        """
        R, K = px.shape
        if self.grid:
            assert dist <= self.cell
            qx, qy = px.reshape(-1), py.reshape(-1)
            parts = self._candidates(np.stack([qx, qy], axis=1), np.repeat(b, K))
            q, g = (np.concatenate(v) for v in zip(*parts))
            near = _sq(self.x[g] - qx[q], self.y[g] - qy[q]) < dist * dist
            out = np.zeros(R * K, bool)
            out[q[near]] = True
            return out.reshape(R, K)
        if R == 1:   # one point set (a respawn): outer differences, no 3-D broadcasting
            d2 = _sq(np.subtract.outer(self._xT[:, b[0]], px[0]), np.subtract.outer(self._yT[:, b[0]], py[0]))
            return (d2 < dist * dist).any(axis=0)[None]
        # (M, R*K): each trial's object column repeated for its K points (contiguous rows).
        d2 = _sq(self._xT.take(b, axis=1).repeat(K, axis=1) - px.ravel(),
                 self._yT.take(b, axis=1).repeat(K, axis=1) - py.ravel())
        return (d2 < dist * dist).any(axis=0).reshape(R, K)

    def occupied_at(self, x: float, y: float, b: int, dist: float) -> bool:
        """``occupied`` for one point (x, y) of trial b (a respawn's first candidate)."""
        if self.grid:
            return bool(self.occupied(np.array([[x]]), np.array([[y]]), np.array([b]), dist)[0, 0])
        d2 = _sq_(self._xT[:, b] - x, self._yT[:, b] - y)
        return np.count_nonzero(d2 < dist * dist) > 0

    def query_xy(self, qxy, qb, ignore):
        """``query`` for query positions as (2, Q) coordinate rows."""
        if not self.grid:
            return self._query_dense(qxy, qb, ignore)
        return self.query(qxy[0], qxy[1], qb, ignore)

    def _query_dense(self, qxy, qb, ignore):
        """``query`` on the (M, Q) distances: the nearest object of a query with one in reach is
        the first (lowest index) object at its minimum distance, so no candidate pairs are sorted."""
        Q = qb.size
        d2, d2min = self._dist_dense(qxy, qb)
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

    def _dist_dense(self, qxy, qb):
        """(M, Q) squared distances of the query points (2, Q) to the objects of their trials,
        and their minimum over the objects (inf without objects)."""
        if self.M * qb.size <= _XY_GATHER_MAX:
            d = self._xyT.take(qb, axis=2)       # (2, M, Q): both coordinates in each call
            d -= qxy[:, None, :]
            d *= d
            d2 = d[0]
            d2 += d[1]                           # dx*dx + dy*dy, as ``_sq``
        else:
            # Large queries: the 2-D gathers from (M, B) rows are the cheaper (measured).
            dx, dy = self._xT.take(qb, axis=1), self._yT.take(qb, axis=1)
            dx -= qxy[0]
            dy -= qxy[1]
            d2 = _sq_(dx, dy)
        return d2, (d2.min(axis=0) if self.M else np.full(qb.size, np.inf))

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


def nearest_object(pos, opos, on_floor, radius, ignore, method: str = "auto"):
    """Nearest floor object within ``radius`` of each robot, and the same ignoring one object each.

    Args:
        pos: (B, N, 2) robot positions; opos: (B, M, 2) object positions; on_floor: (B, M) bool.
        ignore: (B, N) int object each robot disregards (-1 none), e.g. the one it just failed on.
        method: "auto" (dense up to ``DENSE_MAX_OBJECTS`` objects a trial), "dense" or "grid".
    Returns:
        any_hit: (B, N) nearest floor object in reach, -1 none (what a returning robot avoids);
        hit: (B, N) nearest floor object in reach other than ``ignore``, -1 none;
        still: (B, N) bool, the ignored object is still in reach.
    """
    pos = np.asarray(pos, float)
    B, N, _ = pos.shape
    opos = np.ascontiguousarray(opos, dtype=float)
    half = float(max(np.abs(pos).max(initial=1.0), np.abs(opos).max(initial=1.0))) + radius
    oc = ObjectContacts(opos, np.ascontiguousarray(on_floor, dtype=bool), radius, half, grid=_grid(method, opos.shape[1], DENSE_MAX_OBJECTS))
    qb = np.repeat(np.arange(B), N)
    a, h, s, _ = oc.query(pos[..., 0].ravel(), pos[..., 1].ravel(), qb, np.asarray(ignore).ravel())
    return a.reshape(B, N), h.reshape(B, N), s.reshape(B, N)
