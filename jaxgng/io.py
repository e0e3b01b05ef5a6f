"""Reading clouds from disk (PLY, PCD, XYZ via Open3D) as f32[D, 3 | 6] arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxgng._open3d import open3d


def read_cloud(path, *, colors: bool = True) -> np.ndarray:
    """A point cloud file as f32[D, 6] (xyz + rgb in [0, 1]) or f32[D, 3] when it has no colour.

    Args:
      path: a .ply, .pcd, .xyz, .xyzrgb or .pts file.
      colors: keep the colours when the file has them.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such cloud file: {path}")
    cloud = open3d().io.read_point_cloud(str(path))
    xyz = np.asarray(cloud.points, dtype=np.float32)
    if len(xyz) == 0:
        raise ValueError(f"{path} holds no points (or is not a point cloud Open3D can read)")
    if colors and cloud.has_colors():
        return np.concatenate([xyz, np.asarray(cloud.colors, dtype=np.float32)], axis=1)
    return xyz
