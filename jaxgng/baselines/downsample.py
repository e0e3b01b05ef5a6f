"""Voxel and octree downsampling (Open3D) with the parameter searched to give a point count.

Open3D is loaded on first use only (``jaxgng._util.open3d.open3d``).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from jaxgng._util.checks import check_points
from jaxgng._util.geometry import voxel_means
from jaxgng._util.open3d import open3d, point_array, to_point_cloud


@dataclasses.dataclass(frozen=True)
class Downsampled:
    """A downsampled cloud and how it was found.

    Attributes:
      points: f32[n, 3 | 6] the kept points (voxel / leaf means of the input features).
      parameter: the voxel size in metres, or ``(depth, size_expand)`` for the octree.
      seconds: one downsampling at ``parameter`` (what Table 5 times).
      search_seconds: the whole parameter search.
      tries: downsamplings tried by the search.
    """

    points: np.ndarray
    parameter: object
    seconds: float
    search_seconds: float
    tries: int


def _check(points, target, tolerance):
    cloud = check_points(points, "points")
    if not isinstance(target, (int, np.integer)) or isinstance(target, bool) or target < 1:
        raise ValueError(f"target must be a positive int; got {target!r}")
    if target > len(cloud):
        raise ValueError(f"target {target} exceeds the {len(cloud)} points of the cloud")
    if not 0.0 < float(tolerance) < 1.0:
        raise ValueError(f"tolerance is a fraction in (0, 1), e.g. 0.02; got {tolerance!r}")
    return cloud


def voxel_downsample(points, voxel_size: float) -> np.ndarray:
    """f32[n, F]: Open3D ``voxel_down_sample`` (the mean of the points in each voxel)."""
    return voxel_means(check_points(points, "points"), voxel_size)


def voxel_to_count(points, target: int = 2000, *, tolerance: float = 0.02, max_tries: int = 60):
    """Voxel downsampling with the voxel size bisected until ``target * (1 +- tolerance)`` points.

    The count falls (almost) monotonically with the voxel size, so a bisection on its logarithm
    converges; the bracket starts at [1e-4 x, 1 x] the bounding-box diagonal.

    Returns:
      A ``Downsampled``; ValueError if no size in ``max_tries`` lands in the band.
    """
    cloud = _check(points, target, tolerance)
    pcd = to_point_cloud(cloud)
    start = time.perf_counter()
    diagonal = float(np.linalg.norm(np.ptp(cloud[:, :3], axis=0))) or 1.0
    low, high = np.log(diagonal * 1e-4), np.log(diagonal)
    best = None
    tries = 0
    for tries in range(1, max_tries + 1):  # noqa: B007 (reported in the result)
        size = float(np.exp(0.5 * (low + high)))
        count = len(pcd.voxel_down_sample(size).points)
        if abs(count - target) <= tolerance * target:
            best = size
            break
        if count > target:
            low = np.log(size)
        else:
            high = np.log(size)
    if best is None:
        raise ValueError(
            f"no voxel size gave {target} +- {tolerance:.0%} points in {max_tries} tries"
        )
    search = time.perf_counter() - start
    start = time.perf_counter()
    kept = pcd.voxel_down_sample(best)
    seconds = time.perf_counter() - start
    return Downsampled(point_array(kept, cloud.shape[1]), best, seconds, search, tries)


def octree_downsample(points, depth: int, size_expand: float) -> np.ndarray:
    """f32[n, F]: one point per occupied leaf of an Open3D octree: the mean of its points.

    Args:
      points: f32[D, 3 | 6].
      depth: the octree's ``max_depth``.
      size_expand: Open3D's ``size_expand`` (the root cube is the bounding box enlarged by this
        fraction), which shifts and scales the leaf grid continuously at a fixed depth.
    """
    cloud = check_points(points, "points")
    return _octree_means(cloud, to_point_cloud(cloud), depth, size_expand)


def _octree_means(cloud, pcd, depth, size_expand):
    o3d = open3d()
    octree = o3d.geometry.Octree(max_depth=int(depth))
    octree.convert_from_point_cloud(pcd, size_expand=float(size_expand))
    groups = []

    def visit(node, info):
        if isinstance(node, o3d.geometry.OctreeLeafNode):
            groups.append(np.asarray(node.indices))
        return False

    octree.traverse(visit)
    return np.stack([cloud[g].mean(axis=0) for g in groups]).astype(np.float32)


def octree_to_count(
    points, target: int = 2000, *, tolerance: float = 0.02, depths=range(3, 11), tries: int = 40
):
    """Octree downsampling with (depth, size_expand) searched for ``target * (1 +- tolerance)``.

    At each depth the leaf count falls as ``size_expand`` grows (larger leaves), not strictly;
    the depth whose range brackets the target is bisected on ``size_expand`` in [0, 1].

    Returns:
      A ``Downsampled`` with ``parameter = (depth, size_expand)``.
    """
    cloud = _check(points, target, tolerance)
    pcd = to_point_cloud(cloud)
    start = time.perf_counter()
    count = 0

    def leaves(depth, expand):
        nonlocal count
        count += 1
        return len(_octree_means(cloud, pcd, depth, expand))

    found = None
    for depth in depths:
        if leaves(depth, 0.0) < target * (1 - tolerance):
            continue  # too coarse even with the tightest cube
        low, high = 0.0, 1.0
        for _ in range(tries):
            expand = 0.5 * (low + high)
            n = leaves(depth, expand)
            if abs(n - target) <= tolerance * target:
                found = (depth, expand)
                break
            if n > target:
                low = expand
            else:
                high = expand
        if found is not None:
            break
    if found is None:
        raise ValueError(f"no octree (depth, size_expand) gave {target} +- {tolerance:.0%} points")
    search = time.perf_counter() - start
    start = time.perf_counter()
    kept = _octree_means(cloud, pcd, *found)
    seconds = time.perf_counter() - start
    return Downsampled(kept, found, seconds, search, count)
