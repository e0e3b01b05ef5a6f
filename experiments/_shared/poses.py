"""Pose metrics and random moves shared by the calibration experiments (Tables 6 and 7, exact
truth)."""

from __future__ import annotations

import numpy as np


def project_rotation(rotation: np.ndarray) -> np.ndarray:
    """The nearest rotation (SVD), as the data README asks before arccos((tr - 1) / 2)."""
    u, _, vt = np.linalg.svd(rotation)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def pose_errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) of two 4x4 transforms."""
    delta = project_rotation(estimate[:3, :3]).T @ project_rotation(truth[:3, :3])
    cosine = np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cosine))), float(
        np.linalg.norm(estimate[:3, 3] - truth[:3, 3])
    )


def add_error(points: np.ndarray, estimate: np.ndarray, truth: np.ndarray) -> float:
    """Mean distance between ``points`` moved by ``estimate`` and by ``truth`` (metres)."""
    xyz = np.asarray(points)[:, :3].astype(np.float64)
    moved = xyz @ estimate[:3, :3].T + estimate[:3, 3]
    reference = xyz @ truth[:3, :3].T + truth[:3, 3]
    return float(np.mean(np.linalg.norm(moved - reference, axis=1)))


def random_rigid(rng: np.random.Generator, max_translation: float = 1.0) -> np.ndarray:
    """f64[4, 4]: a uniformly random rotation (a normalised Gaussian quaternion) and a shift
    uniform in +-``max_translation`` per axis (up to sqrt(3) m; Table 6 draws its own, of length
    at most 1 m). Table 7 and exact_truth move their clouds with it; the draws are kept as
    they are so that the seeded trials in docs/multiview.md stay reproducible."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    move = np.eye(4)
    move[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    move[:3, 3] = rng.uniform(-max_translation, max_translation, size=3)
    return move
