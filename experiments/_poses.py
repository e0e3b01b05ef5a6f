"""Pose metrics shared by the calibration experiments (Tables 6 and 7)."""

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
