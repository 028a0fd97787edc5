"""Contact queries: which robot or object is within touching distance of each robot.

Dense all-pairs distances over a batch of trials: (B, N, N) for robots, (B, N, M) for objects.
The answer of a query is the index of the nearest eligible neighbour within ``radius``, or -1.
Ties go to the lower index (``argmin``), so every implementation agrees exactly.
"""
from __future__ import annotations

import numpy as np


def _sqdist(a, b):
    d = a[:, :, None, :] - b[:, None, :, :]
    return np.einsum("bnmk,bnmk->bnm", d, d)


def nearest_robot(pos, active, radius):
    """Nearest other active robot within ``radius`` of each robot.

    Args:
        pos: (B, N, 2) positions; active: (B, N) bool (resting robots neither see nor are seen).
    Returns:
        (B, N) int index of the neighbour, -1 when none (or when the robot itself is inactive).
    """
    d2 = _sqdist(pos, pos)
    n = pos.shape[1]
    d2[:, np.arange(n), np.arange(n)] = np.inf
    d2 = np.where(active[:, None, :] & active[:, :, None], d2, np.inf)
    j = d2.argmin(axis=2)
    hit = np.take_along_axis(d2, j[..., None], axis=2)[..., 0] < radius * radius
    return np.where(hit, j, -1)


def nearest_object(pos, opos, on_floor, radius, ignore):
    """Nearest floor object within ``radius`` of each robot, and the same ignoring one object each.

    Args:
        pos: (B, N, 2) robot positions; opos: (B, M, 2) object positions; on_floor: (B, M) bool.
        ignore: (B, N) int object each robot disregards (-1 none), e.g. the one it just failed on.
    Returns:
        any_hit: (B, N) nearest floor object in reach, -1 none (what a returning robot avoids);
        hit: (B, N) nearest floor object in reach other than ``ignore``, -1 none;
        still: (B, N) bool, the ignored object is still in reach.
    """
    d2 = np.where(on_floor[:, None, :], _sqdist(pos, opos), np.inf)
    r2 = radius * radius
    j = d2.argmin(axis=2)
    any_hit = np.where(np.take_along_axis(d2, j[..., None], axis=2)[..., 0] < r2, j, -1)
    has = ignore >= 0
    idx = np.where(has, ignore, 0)[..., None]
    still = has & (np.take_along_axis(d2, idx, axis=2)[..., 0] < r2)
    np.put_along_axis(d2, idx, np.where(has[..., None], np.inf, np.take_along_axis(d2, idx, axis=2)), axis=2)
    j = d2.argmin(axis=2)
    hit = np.where(np.take_along_axis(d2, j[..., None], axis=2)[..., 0] < r2, j, -1)
    return any_hit, hit, still
