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
        if self.shape == "square":
            return self.half - np.abs(pos).max(axis=-1)
        return self.half - np.hypot(pos[..., 0], pos[..., 1])

    def wall_normal(self, pos):
        """Outward unit normal of the nearest wall at each position. Shape (..., 2)."""
        if self.shape == "square":
            ax = np.abs(pos)
            along_x = ax[..., 0] >= ax[..., 1]
            n = np.zeros_like(pos)
            n[..., 0] = np.where(along_x, np.sign(pos[..., 0]), 0.0)
            n[..., 1] = np.where(along_x, 0.0, np.sign(pos[..., 1]))
            n[(n == 0).all(axis=-1)] = (1.0, 0.0)
            return n
        r = np.hypot(pos[..., 0], pos[..., 1])[..., None]
        return np.where(r > 0, pos / np.where(r > 0, r, 1.0), np.array([1.0, 0.0]))

    def clamp(self, pos, margin: float):
        """Positions pulled back to at least ``margin`` inside the wall (new array)."""
        lim = self.half - margin
        if self.shape == "square":
            return np.clip(pos, -lim, lim)
        r = np.hypot(pos[..., 0], pos[..., 1])[..., None]
        scale = np.where(r > lim, lim / np.where(r > 0, r, 1.0), 1.0)
        return pos * scale

    def sample_floor(self, rng: np.random.Generator, n: int, margin: float):
        """n points uniform on the floor: inside the wall by ``margin``, outside the nest by ``margin``.

        Rejection sampling from the bounding square; returns (n, 2).
        """
        out = np.empty((0, 2))
        lim = self.half - margin
        while len(out) < n:
            cand = rng.uniform(-lim, lim, size=(max(8, 2 * (n - len(out))), 2))
            ok = (self.wall_gap(cand) >= margin) & (np.hypot(cand[:, 0], cand[:, 1]) >= self.nest_radius + margin)
            out = np.concatenate([out, cand[ok]])
        return out[:n]

    def sample_nest(self, rng: np.random.Generator, n: int, margin: float):
        """n points uniform in the nest disc shrunk by ``margin``; returns (n, 2)."""
        r = (self.nest_radius - margin) * np.sqrt(rng.random(n))
        a = rng.random(n) * 2 * np.pi
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
