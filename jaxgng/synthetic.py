"""Coloured scenes the project makes itself, for demos and tests (no downloads)."""

from __future__ import annotations

import numpy as np


def room_cloud(n_points: int = 60_000, *, seed: int = 0, noise: float = 0.003) -> np.ndarray:
    """A coloured room as f32[n, 6]: floor, two walls, a table and a box, with sensor-like noise.

    Every surface has its own colour and a stripe texture, so colour carries information.

    Args:
      n_points: points to sample, spread over the surfaces by area.
      seed: integer seed.
      noise: standard deviation of Gaussian noise on the positions, in metres.
    """
    rng = np.random.default_rng(seed)
    # (origin, edge u, edge v, rgb) rectangles, metres, z up
    surfaces = [
        ((0.0, 0.0, 0.0), (4.0, 0, 0), (0, 3.0, 0), (0.55, 0.45, 0.35)),  # floor
        ((0.0, 3.0, 0.0), (4.0, 0, 0), (0, 0, 2.5), (0.85, 0.85, 0.80)),  # back wall
        ((0.0, 0.0, 0.0), (0, 3.0, 0), (0, 0, 2.5), (0.60, 0.75, 0.85)),  # side wall
        ((1.5, 1.0, 0.75), (1.2, 0, 0), (0, 0.8, 0), (0.70, 0.20, 0.15)),  # table top
        ((3.0, 2.2, 0.0), (0.5, 0, 0), (0, 0, 0.6), (0.20, 0.55, 0.25)),  # box front
        ((3.0, 2.2, 0.6), (0.5, 0, 0), (0, 0.5, 0), (0.15, 0.45, 0.20)),  # box top
    ]
    areas = np.array([np.linalg.norm(np.cross(u, v)) for _, u, v, _ in surfaces])
    counts = rng.multinomial(n_points, areas / areas.sum())
    parts = []
    for (origin, u, v, rgb), count in zip(surfaces, counts):
        a, b = rng.uniform(size=(2, count, 1))
        xyz = np.asarray(origin) + a * np.asarray(u) + b * np.asarray(v)
        stripe = 0.15 * (np.floor(8 * a) % 2)  # texture along u
        colour = np.clip(np.asarray(rgb) - stripe, 0, 1)
        parts.append(np.concatenate([xyz, colour], axis=1))
    cloud = np.concatenate(parts)
    cloud[:, :3] += rng.normal(scale=noise, size=(len(cloud), 3))
    return cloud[rng.permutation(len(cloud))].astype(np.float32)
