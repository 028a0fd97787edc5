"""Geometry of the arena and the central nest (paper Sec. II, III-B).

The arena is centred on the origin: a square of side ``side`` or a disc of radius ``radius``;
the nest is a disc of radius ``nest_radius`` at the origin. Positions are arrays (..., 2) in
metres. Nothing here draws random numbers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Arena:
    shape: str          # "square" | "circle"
    half: float         # half the side (square) or the radius (circle)
    nest_radius: float

    @classmethod
    def from_config(cls, arena) -> "Arena":
        half = arena.side / 2 if arena.shape == "square" else arena.radius
        return cls(arena.shape, float(half), float(arena.nest_radius))

    @property
    def area(self) -> float:
        return 4 * self.half**2 if self.shape == "square" else np.pi * self.half**2

    def wall_gap(self, pos):
        """Distance from each position to the arena wall (negative outside). Shape (...)."""
        return self.wall_gap_xy(pos[..., 0], pos[..., 1])

    def wall_gap_xy(self, x, y):
        """``wall_gap`` of positions given as coordinate arrays."""
        if self.shape == "square":
            return self.half - np.maximum(np.abs(x), np.abs(y))
        return self.half - np.hypot(x, y)

    def wall_gap_rows(self, xy):
        """``wall_gap`` of positions given as (2, ...) coordinate rows."""
        if self.shape == "square":
            a = np.abs(xy)
            return self.half - np.maximum(a[0], a[1])
        return self.half - np.hypot(xy[0], xy[1])

    def wall_normal(self, pos):
        """Outward unit normal of the nearest wall at each position. Shape (..., 2)."""
        return np.stack(self.wall_normal_xy(pos[..., 0], pos[..., 1]), axis=-1)

    def wall_normal_xy(self, x, y):
        """``wall_normal`` of positions given as coordinate arrays; returns (nx, ny)."""
        if self.shape == "square":
            along_x = np.abs(x) >= np.abs(y)
            nx = np.where(along_x, np.sign(x), 0.0)
            ny = np.where(along_x, 0.0, np.sign(y))
            origin = (nx == 0) & (ny == 0)
            return np.where(origin, 1.0, nx), ny
        r = np.hypot(x, y)
        inside = r > 0
        r = np.where(inside, r, 1.0)
        return np.where(inside, x / r, 1.0), np.where(inside, y / r, 0.0)

    def walls_ahead(self, x, y, hx, hy, margin: float, rows=None):
        """The walls within ``margin`` of each position that the heading points into.

        Square: each of the two walls nearest a position (x = +-half, y = +-half) counts on its
        own, so a robot in a corner within reach of both sees both. Circle: the one wall.

        Args:
            x, y, hx, hy: (C,) positions and headings; rows: their rows of ``half`` when it is
                one value per row (a mixed batch), else None.
        Returns:
            (into, nx, ny): (C,) bool, some wall ahead; the sum of the outward unit normals of
            the walls ahead (a zero vector where none is).
        """
        half = self.half if np.ndim(self.half) == 0 or rows is None else self.half[rows]
        if self.shape == "square":
            sx, sy = np.sign(x), np.sign(y)
            nx = np.where((half - np.abs(x) < margin) & (hx * sx > 0), sx, 0.0)
            ny = np.where((half - np.abs(y) < margin) & (hy * sy > 0), sy, 0.0)
            return (nx != 0) | (ny != 0), nx, ny
        wx, wy = self.wall_normal_xy(x, y)
        into = (half - np.hypot(x, y) < margin) & (hx * wx + hy * wy > 0)
        return into, np.where(into, wx, 0.0), np.where(into, wy, 0.0)

    def clamp(self, pos, margin: float):
        """Positions pulled back to at least ``margin`` inside the wall (new array)."""
        return np.stack(self.clamp_xy(pos[..., 0], pos[..., 1], margin), axis=-1)

    def clamp_xy(self, x, y, margin: float):
        """``clamp`` of positions given as coordinate arrays; returns new (x, y)."""
        lim = self.half - margin
        if self.shape == "square":
            x, y = np.maximum(x, -lim), np.maximum(y, -lim)
            return np.minimum(x, lim, out=x), np.minimum(y, lim, out=y)
        r = np.hypot(x, y)
        scale = np.where(r > lim, lim / np.where(r > 0, r, 1.0), 1.0)
        return x * scale, y * scale

    def clamp_rows(self, xy, margin: float):
        """``clamp`` of positions given as (2, ...) coordinate rows, in place in ``xy``."""
        lim = self.half - margin
        if self.shape == "square":
            np.maximum(xy, -lim, out=xy)
            return np.minimum(xy, lim, out=xy)
        r = np.hypot(xy[0], xy[1])
        xy *= np.where(r > lim, lim / np.where(r > 0, r, 1.0), 1.0)
        return xy

    def on_floor(self, pts, margin: float):
        """(K,) bool: points inside the wall by ``margin`` and outside the nest by ``margin``."""
        return (self.wall_gap(pts) >= margin) & (np.hypot(pts[:, 0], pts[:, 1]) >= self.nest_radius + margin)

    def sample_floor(self, rng: np.random.Generator, n: int, margin: float):
        """n points uniform on the floor: inside the wall by ``margin``, outside the nest by ``margin``.

        Rejection sampling from the bounding square; returns (n, 2).
        """
        out = np.empty((0, 2))
        lim = self.half - margin
        while len(out) < n:
            cand = rng.uniform(-lim, lim, size=(max(8, 2 * (n - len(out))), 2))
            out = np.concatenate([out, cand[self.on_floor(cand, margin)]])
        return out[:n]

    def sample_nest(self, rng: np.random.Generator, n: int, margin: float):
        """n points uniform in the nest disc shrunk by ``margin``; returns (n, 2)."""
        r = (self.nest_radius - margin) * np.sqrt(rng.random(n))
        a = rng.random(n) * 2 * np.pi
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
