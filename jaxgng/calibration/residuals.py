"""What to trust in a calibration without ground truth: how far each camera's points lie from the
surfaces the other cameras see, and how much each pair of cameras overlaps.

A camera placed right lays its points on the surfaces the others see (to the sensor's noise);
one placed 5 cm off lies about 5 cm from them wherever a surface faces the error. Per point the
distance is point-to-plane, to the nearest point of the other placed cameras (the plane through
it with its PCA normal), so a surface sampled coarsely does not read as an error; points with no
other camera's point within ``radius`` are not compared (that part of the view is seen by this
camera alone). ``jaxgng.viz.render.render_calibration`` draws these numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgng._util.geometry import move, voxel
from jaxgng.analysis.walkable import _pca_normals

NORMAL_NEIGHBOURS = 12


@dataclasses.dataclass(frozen=True)
class CalibrationResiduals:
    """Per-camera residuals and pairwise overlaps of a calibration (``calibration_residuals``).

    Attributes:
      points: per camera f32[n_c, 3] the points compared, in the reference camera's frame, or
        None for a camera that is not placed.
      distance: per camera f64[n_c] each point's point-to-plane distance (m) to the nearest other
        placed camera's surface; NaN where no other camera has a point within ``radius``.
      residual_m: per camera the median of its finite ``distance`` (m), or None (not placed, or
        overlapping no other camera).
      overlap: f64[C, C] the fraction of camera i's points with a point of camera j within
        ``radius`` (1 on the diagonal of a placed camera; NaN in the rows and columns of cameras
        that are not placed).
      radius: the neighbourhood radius used (m).
    """

    points: list
    distance: list
    residual_m: list
    overlap: np.ndarray
    radius: float


def calibration_residuals(
    result,
    clouds=None,
    *,
    radius: float = 0.15,
    voxel_size: float = 0.02,
    max_points: int = 30_000,
    seed: int = 0,
) -> CalibrationResiduals:
    """How far each placed camera's points lie from the other placed cameras' surfaces.

    Args:
      result: a ``MultiViewResult`` (its ``poses``; ``maps`` when ``clouds`` is None).
      clouds: per camera f32[D_c, 3 | 6] its cloud in its own frame (what was calibrated), or
        None to compare the cameras' map nodes (coarser: a map's nodes are 5-20 cm apart).
      radius: points farther than this from every other camera's points are not compared (m);
        it must exceed the errors to be seen.
      voxel_size: the clouds are voxel-averaged at this size first (m; 0: as they are).
      max_points: at most this many points per camera (a seeded random subset).
      seed: integer seed of the subset.

    Returns:
      A ``CalibrationResiduals``.
    """
    from scipy.spatial import cKDTree

    poses = list(result.poses)
    n = len(poses)
    if clouds is None:
        clouds = [nodes for nodes, _ in result.maps]
    if len(clouds) != n:
        raise ValueError(f"give one cloud per camera: {len(clouds)} clouds for {n} cameras")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number of metres; got {radius}")
    if isinstance(max_points, bool) or not isinstance(max_points, (int, np.integer)):
        raise ValueError(f"max_points must be a positive int; got {max_points!r}")
    if max_points < 1:
        raise ValueError(f"max_points must be a positive int; got {max_points!r}")
    rng = np.random.default_rng(seed)
    points: list = [None] * n
    for c, pose in enumerate(poses):
        if pose is None:
            continue
        cloud = np.asarray(clouds[c], np.float32)
        if cloud.ndim != 2 or cloud.shape[1] not in (3, 6):
            raise ValueError(f"clouds[{c}] must be [D, 3] or [D, 6]; got shape {cloud.shape}")
        cloud = cloud[np.isfinite(cloud).all(axis=1)]
        if voxel_size and len(cloud):
            cloud = voxel(cloud, voxel_size)
        if len(cloud) > max_points:
            cloud = cloud[np.sort(rng.choice(len(cloud), max_points, replace=False))]
        points[c] = move(cloud[:, :3], np.asarray(pose, np.float64))
    placed = [c for c in range(n) if points[c] is not None and len(points[c])]
    trees = {c: cKDTree(points[c]) for c in placed}
    normals = {
        c: _pca_normals(points[c].astype(np.float64), min(NORMAL_NEIGHBOURS, len(points[c])))
        for c in placed
    }
    overlap = np.full((n, n), np.nan)
    distance: list = [None] * n
    residual: list = [None] * n
    for c in placed:
        overlap[c, c] = 1.0
        nearest = np.full(len(points[c]), np.inf)
        plane = np.full(len(points[c]), np.nan)
        for other in placed:
            if other == c:
                continue
            gap, index = trees[other].query(points[c], distance_upper_bound=radius)
            hit = np.isfinite(gap)
            overlap[c, other] = float(hit.mean())
            closer = hit & (gap < nearest)
            offset = points[c][closer] - points[other][index[closer]]
            plane[closer] = np.abs(np.sum(offset * normals[other][index[closer]], axis=1))
            nearest[closer] = gap[closer]
        distance[c] = plane
        seen = np.isfinite(plane)
        residual[c] = float(np.median(plane[seen])) if seen.any() else None
    for c in range(n):
        if points[c] is not None and c not in placed:  # placed, but an empty cloud
            distance[c] = np.zeros(0)
    return CalibrationResiduals(
        points=points,
        distance=distance,
        residual_m=residual,
        overlap=overlap,
        radius=float(radius),
    )
