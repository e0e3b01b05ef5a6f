"""Point-cloud files in and out (PLY, PCD, XYZ, PTS), checked before they are read.

Common binary PLYs are read with numpy (``jaxgng/io/ply.py``), the rest by Open3D."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxgng._util.open3d import open3d
from jaxgng._util.origin import is_far
from jaxgng.io.atomic import _write_atomically, write_failed
from jaxgng.io.filecheck import check_cloud_file
from jaxgng.io.ply import read_ply_vertices

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzrgb", ".xyzn", ".pts")


def read_cloud(path, *, colors: bool = True) -> np.ndarray:
    """A point cloud file as f32[D, 6] (xyz + rgb in [0, 1]) or f32[D, 3] when it has no colour.

    Rows holding NaN or Inf come back as the file stores them (``fit`` drops them with a
    warning; the command line too). A cloud whose mean lies 256 m or more from the origin
    (survey, LiDAR, GIS coordinates) comes back as float64 when the file holds more than
    float32's digits (doubles in a PLY; Open3D's other readers), so that ``fit`` can centre it
    without loss (``jaxgng._util.origin``); its colours are rounded to float32 as always.

    Args:
      path: a .ply, .pcd, .xyz, .xyzrgb, .xyzn or .pts file.
      colors: keep the colours when the file has them.

    Raises:
      ValueError: the file is empty, truncated (fewer rows or bytes than its header promises;
        Open3D would read the missing rows as zeros), or not a cloud Open3D can read.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such cloud file: {path}")
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise ValueError(f"{path}: unknown cloud format; use one of {', '.join(CLOUD_SUFFIXES)}")
    check_cloud_file(path)
    if path.suffix.lower() == ".ply":
        fast = read_ply_vertices(path, colors=colors)  # no Open3D for common binary PLYs
        if fast is not None:
            if len(fast) == 0:
                raise ValueError(f"{path} holds no points")
            return fast
    cloud = open3d().io.read_point_cloud(str(path))
    xyz = np.asarray(cloud.points, dtype=np.float64)
    if len(xyz) == 0:
        raise ValueError(f"{path} holds no points (or is not a point cloud Open3D can read)")
    dtype = np.float64 if is_far(xyz) else np.float32
    xyz = xyz.astype(dtype, copy=False)
    if colors and cloud.has_colors():
        rgb = np.asarray(cloud.colors, dtype=np.float32).astype(dtype)
        return np.concatenate([xyz, rgb], axis=1)
    return xyz


def write_cloud(path, cloud, *, overwrite: bool = False) -> Path:
    """Write f32[D, 3 | 6] (xyz, or xyz + rgb in [0, 1]) as a point cloud file, atomically.

    The format follows the suffix (.ply, .pcd, .xyz, ...; Open3D writes it). PLY and PCD store
    colours as 8-bit, so colours come back rounded to multiples of 1/255.

    Args:
      path: the file to write.
      cloud: f32[D, 3] or f32[D, 6].
      overwrite: replace an existing file.

    Returns:
      The path written.
    """
    path = Path(path)
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise ValueError(
            f"cannot tell the cloud format of {path.name}: use one of {', '.join(CLOUD_SUFFIXES)}"
        )
    cloud = _check_cloud(cloud, "cloud")
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[:, :3].astype(np.float64)))
    if cloud.shape[1] == 6:
        pcd.colors = o3d.utility.Vector3dVector(cloud[:, 3:].astype(np.float64))

    def write(temporary: Path) -> None:
        # (on a full disk Open3D's PLY and PCD writers return True: _write_atomically checks
        # the file against its header before it is moved into place)
        if not o3d.io.write_point_cloud(str(temporary), pcd):
            raise write_failed(path, "Open3D's writer reported an error")

    return _write_atomically(path, write, overwrite=overwrite)


def _check_cloud(cloud, name: str) -> np.ndarray:
    """f32[D, 3 | 6] checked; f64 as given for a float64 cloud far from the origin
    (``jaxgng._util.origin``), which float32 would round."""
    array = np.asarray(cloud)
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise ValueError(f"{name} must be [D, 3] or [D, 6] (xyz + rgb); got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise TypeError(f"{name} must hold floats (f32); got {array.dtype}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} holds NaN or infinite values; drop those points first")
    if array.shape[1] == 6 and array.size and (array[:, 3:].min() < 0 or array[:, 3:].max() > 1):
        raise ValueError(f"{name}'s colours must lie in [0, 1] (divide 8-bit colours by 255)")
    if array.dtype.itemsize > 4 and is_far(array[:, :3]):
        return array.astype(np.float64, copy=False)
    return array.astype(np.float32, copy=False)
