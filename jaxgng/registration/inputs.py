"""Checks and small operations on the point sets the registration layer works on.

A point set is f[n, 3] (xyz, e.g. LiDAR or depth without colour) or f[n, 6] (xyz + rgb in
[0, 1]): GNG nodes from ``jaxgng.export_graph``, voxel clouds, or any points. Open3D is loaded
on first use only (``jaxgng._util.open3d``).
"""

from __future__ import annotations

import numpy as np

from jaxgng._util.geometry import transform_xyz, voxel_means
from jaxgng._util.open3d import as_points, to_point_cloud

MIN_POINTS = 3  # a 3-point RANSAC sample


def check_cloud(points, name: str = "points", *, min_points: int = MIN_POINTS) -> np.ndarray:
    """``points`` as f64[n, 3] (xyz) or f64[n, 6] (xyz + rgb in [0, 1]).

    An ``open3d.geometry.PointCloud`` is taken with its colours when it has them.

    Raises:
      TypeError / ValueError naming the fix: not numeric, a wrong width, fewer than
      ``min_points`` rows, NaN / Inf rows, colours outside [0, 1].
    """
    points = as_points(points)
    try:
        array = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(
            f"{name} must be a numeric array f32[n, 3 | 6]; got {type(points)}"
        ) from error
    if array.ndim != 2:
        raise ValueError(
            f"{name} must be a 2-D array [n, 3] (xyz) or [n, 6] (xyz + rgb); got shape "
            f"{array.shape}"
        )
    if array.shape[1] not in (3, 6):
        raise ValueError(
            f"{name} must be [n, 3] (xyz) or [n, 6] (xyz + rgb in [0, 1]); got shape {array.shape}"
        )
    if len(array) < min_points:
        raise ValueError(
            f"{name} has {len(array)} points; registration needs at least {min_points} "
            "(a 3-point RANSAC sample); fit a larger map"
        )
    if not np.all(np.isfinite(array)):
        bad = int(np.sum(~np.all(np.isfinite(array), axis=1)))
        raise ValueError(f"{name} has {bad} rows with NaN or Inf; drop them before registering")
    if has_color(array):
        colours = array[:, 3:]
        if colours.min() < 0.0 or colours.max() > 1.0:
            raise ValueError(
                f"{name} colours must lie in [0, 1]; got [{colours.min():g}, {colours.max():g}] "
                "(divide 8-bit colours by 255)"
            )
    return array


def check_pair(source, target, min_points: int = MIN_POINTS):
    """Both point sets checked (``check_cloud``); they must both have colour or both not."""
    source, target = as_points(source), as_points(target)
    source_shape, target_shape = np.shape(source), np.shape(target)
    if len(source_shape) == 2 and len(target_shape) == 2 and source_shape[1] != target_shape[1]:
        raise ValueError(
            f"source and target must have the same width (both xyz [n, 3] or both xyz + rgb "
            f"[n, 6]); got source [n, {source_shape[1]}] and target [m, {target_shape[1]}]; "
            "to register them on geometry alone pass points[:, :3] for both"
        )
    return (
        check_cloud(source, "source", min_points=min_points),
        check_cloud(target, "target", min_points=min_points),
    )


def has_color(points) -> bool:
    """True for xyz + rgb [n, 6] points, False for xyz-only [n, 3]."""
    return np.shape(points)[1] == 6


def check_transform(matrix, name: str = "init") -> np.ndarray:
    """``matrix`` as a finite f64[4, 4]; ValueError otherwise."""
    array = np.asarray(matrix, dtype=np.float64)
    if array.shape != (4, 4) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be a finite 4x4 matrix; got shape {array.shape}")
    return array


def check_viewpoint(viewpoint, name: str) -> np.ndarray:
    """f64[3]: the sensor position (default: the origin, a camera frame's centre)."""
    point = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be a finite xyz point [3]; got {viewpoint!r}")
    return point


def node_spacing(points) -> float:
    """The median distance from a point to its nearest other point (f[n, >=3] input)."""
    from scipy.spatial import cKDTree

    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    distances, _ = cKDTree(xyz).query(xyz, k=2)
    spacing = float(np.median(distances[:, 1]))
    if not spacing > 0.0:
        raise ValueError(
            "the points have zero spacing (over half of them are duplicates); "
            "deduplicate or voxel-downsample them first"
        )
    return spacing


def transform_points(points, transform) -> np.ndarray:
    """f64[n, F]: the xyz columns moved by the 4x4 ``transform``; other columns kept."""
    points = np.asarray(points, dtype=np.float64)
    transform = np.asarray(transform, dtype=np.float64)
    moved = points.copy()
    moved[:, :3] = transform_xyz(points[:, :3], transform)
    return moved


def voxel_downsample(points, voxel_size: float = 0.01) -> np.ndarray:
    """f32[k, 3 | 6]: the voxel means of a cloud (the paper's 0.01 m).

    ``jaxgng._util.geometry.voxel_means`` after the checks of ``check_cloud``.
    """
    return voxel_means(check_cloud(points, "points"), voxel_size)


def remove_outliers(points, *, neighbours: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """f32[k, 3 | 6]: the cloud without Open3D's statistical outliers (e.g. flying pixels)."""
    cloud = to_point_cloud(check_cloud(points, "points"))
    _, kept = cloud.remove_statistical_outlier(nb_neighbors=int(neighbours), std_ratio=std_ratio)
    return np.asarray(points, dtype=np.float32)[np.asarray(kept, dtype=np.int64)]
