"""Poses and ground truth: pose files, gravity, ``*_gt.log`` pairs, slambook trajectories.

Pose files hold camera-to-world matrices (``X_world = P @ X_cam``); ``*_gt.log`` blocks map the
first frame (source) into the second (target), as the shared data's README says.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _read_text(path: Path) -> list[str]:
    """The lines of a small text file; ValueError naming it when it is empty or not text."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path} is not a text file (a binary file given by mistake?)") from None
    if not text.strip():
        raise ValueError(f"{path} is empty")
    return text.splitlines()


def _read_matrix(path: Path, kind: str, size: str) -> np.ndarray:
    """f64[r, c] of a small text matrix file; errors name the file, its ``kind`` and ``size``."""
    if not path.is_file():
        raise FileNotFoundError(f"no such {kind} file: {path}")
    try:
        return np.loadtxt(_read_text(path), dtype=np.float64, ndmin=2)
    except ValueError as error:
        raise ValueError(f"{path} is not a {size} matrix of numbers ({error})") from None


def _check_transform(matrix: np.ndarray, where: str) -> np.ndarray:
    if matrix.shape != (4, 4):
        raise ValueError(f"{where}: a pose is a 4x4 matrix; got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"{where}: the pose holds NaN or infinite values")
    if not np.allclose(matrix[3], [0, 0, 0, 1], atol=1e-6):
        raise ValueError(f"{where}: the last row of a rigid transform must be 0 0 0 1")
    rotation = matrix[:3, :3]
    # 7-Scenes rotations deviate from orthonormal by up to 3e-4; anything far beyond is not a pose
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-2 or np.linalg.det(rotation) <= 0:
        raise ValueError(f"{where}: the upper-left 3x3 block is not a rotation")
    return matrix


def read_pose(path) -> np.ndarray:
    """A 7-Scenes / SUN3D ``*.pose.txt``: f64[4, 4] camera-to-world (``X_world = P @ X_cam``).

    The matrix is returned as stored (7-Scenes rotations are orthonormal only to about 3e-4:
    project onto SO(3) before measuring small rotation errors).
    """
    path = Path(path)
    return _check_transform(_read_matrix(path, "pose", "4x4"), str(path))


def read_gravity(path) -> np.ndarray:
    """A 7-Scenes ``gravity-direction.txt``: f64[3] unit vector along gravity, world frame.

    Up is its negative; in camera i's frame, gravity is ``P_i[:3, :3].T @ g``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such gravity file: {path}")
    try:
        gravity = np.loadtxt(_read_text(path), dtype=np.float64).reshape(-1)
    except ValueError as error:
        raise ValueError(f"{path} is not 3 numbers ({error})") from None
    if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
        raise ValueError(f"{path}: a gravity direction is 3 finite numbers; got {gravity.size}")
    norm = np.linalg.norm(gravity)
    if norm < 1e-6:
        raise ValueError(f"{path}: the gravity direction is the zero vector")
    return gravity / norm


def read_gt_log(path) -> list[tuple[int, int, np.ndarray]]:
    """A 3DMatch/Redwood ``*_gt.log``: blocks of ``a b n`` and a 4x4 matrix mapping a into b.

    Returns:
      A list of ``(a, b, f64[4, 4])`` with ``X_b = T @ X_a``, in file order.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    lines = [line.split() for line in _read_text(path) if line.strip()]
    if not lines or len(lines) % 5:
        raise ValueError(
            f"{path}: a .log file holds blocks of 5 lines (header 'a b n' + 4 matrix rows); "
            f"got {len(lines)} non-empty lines"
        )
    pairs = []
    for block in range(0, len(lines), 5):
        where = f"{path}, line block {block // 5 + 1}"
        header, rows = lines[block], lines[block + 1 : block + 5]
        try:
            a, b = int(header[0]), int(header[1])
            matrix = np.array([[float(value) for value in row] for row in rows], np.float64)
        except (ValueError, IndexError):
            raise ValueError(f"{where}: expected 'a b n' then 4 rows of 4 numbers") from None
        pairs.append((a, b, _check_transform(matrix, where)))
    return pairs


def read_slambook_poses(path) -> list[np.ndarray]:
    """slambook ``pose.txt``: one ``tx ty tz qx qy qz qw`` line per view, camera-to-world.

    Returns:
      A list of f64[4, 4] camera-to-world matrices, one per line (the quaternion normalised).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such pose file: {path}")
    poses = []
    for number, line in enumerate(_read_text(path), start=1):
        if not line.strip():
            continue
        try:
            values = np.array([float(value) for value in line.split()], np.float64)
        except ValueError:
            raise ValueError(f"{path}, line {number}: not numbers: {line!r}") from None
        if values.shape != (7,) or not np.all(np.isfinite(values)):
            raise ValueError(f"{path}, line {number}: expected 7 numbers tx ty tz qx qy qz qw")
        norm = np.linalg.norm(values[3:])
        if abs(norm - 1) > 1e-2:
            raise ValueError(f"{path}, line {number}: the quaternion has norm {norm:.4f}, not 1")
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_rotation(values[3:] / norm)
        pose[:3, 3] = values[:3]
        poses.append(pose)
    if not poses:
        raise ValueError(f"{path} holds no pose")
    return poses


def quaternion_to_rotation(quaternion) -> np.ndarray:
    """f64[3, 3] rotation of a unit quaternion given as ``(qx, qy, qz, qw)`` (Eigen's order)."""
    x, y, z, w = np.asarray(quaternion, np.float64)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
