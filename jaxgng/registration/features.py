"""Node normals, FPFH (+ colour) features and their matching (paper section 4.1).

Normals come from the covariance of each node's nearest nodes (Open3D), turned towards the
sensor; the features are Open3D's 33-bin FPFH, with the node rgb appended when the points have
colour (xyz-only points get the FPFH alone).
"""

from __future__ import annotations

import math

import numpy as np

from jaxgng._util.open3d import open3d
from jaxgng.registration.inputs import (
    MIN_POINTS,
    check_cloud,
    check_viewpoint,
    has_color,
    to_point_cloud,
)


def cloud_with_normals(points, neighbours: int, viewpoint):
    """An Open3D cloud of f64[n, 3 | 6] ``points`` with normals from ``neighbours`` nearest
    points, oriented towards ``viewpoint`` f64[3]."""
    o3d = open3d()
    cloud = to_point_cloud(points)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(neighbours)))
    cloud.orient_normals_towards_camera_location(np.asarray(viewpoint, np.float64))
    return cloud


def estimate_normals_and_features(
    points,
    *,
    normal_neighbours: int = 30,
    feature_neighbours: int = 50,
    color_weight: float = 0.0,
    viewpoint=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Node normals and FPFH (+ colour) features (section 4.1).

    Args:
      points: f32[n, 6] nodes (xyz + rgb in [0, 1]) or f32[n, 3] (xyz only).
      normal_neighbours: nodes in each normal's covariance (30 in the paper).
      feature_neighbours: nodes in each FPFH (50 in the paper).
      color_weight: factor on the appended rgb (FPFH bins sum to 100 per sub-histogram, so a
        weight of 0 keeps the colour columns but makes them inert; see docs/registration.md).
        Ignored for xyz-only points.
      viewpoint: f[3] sensor position the normals are turned towards (default: the origin,
        the camera centre of points in a camera frame).

    Returns:
      ``(normals f64[n, 3], features f64[n, 36])``: unit normals, then 33 FPFH bins and rgb;
      for xyz-only points the features are f64[n, 33].
    """
    o3d = open3d()
    array = check_cloud(points, "points")
    for value, label in (
        (normal_neighbours, "normal_neighbours"),
        (feature_neighbours, "feature_neighbours"),
    ):
        if not (isinstance(value, (int, np.integer)) and value >= 3):
            raise ValueError(f"{label} must be an integer >= 3; got {value!r}")
    if not (math.isfinite(color_weight) and color_weight >= 0):
        raise ValueError(f"color_weight must be a finite number >= 0; got {color_weight!r}")
    cloud = cloud_with_normals(array, normal_neighbours, check_viewpoint(viewpoint, "viewpoint"))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamKNN(int(feature_neighbours))
    )
    features = np.asarray(fpfh.data).T
    if has_color(array):
        features = np.concatenate([features, color_weight * array[:, 3:6]], axis=1)
    return np.asarray(cloud.normals), features


def match_features(source_features, target_features, *, mutual: bool = False) -> np.ndarray:
    """i64[k, 2] (source index, target index): nearest target feature of each source feature.

    With ``mutual``, only pairs that are each other's nearest neighbour; falls back to all
    forward pairs when fewer than 3 are mutual.
    """
    from scipy.spatial import cKDTree

    _, forward = cKDTree(target_features).query(source_features, k=1)
    pairs = np.stack([np.arange(len(source_features)), forward], axis=1).astype(np.int64)
    if mutual:
        _, backward = cKDTree(source_features).query(target_features, k=1)
        keep = backward[forward] == np.arange(len(source_features))
        if np.sum(keep) >= MIN_POINTS:
            pairs = pairs[keep]
    return pairs
