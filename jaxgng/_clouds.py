"""Small point-cloud helpers shared by the multi-camera modules (numpy, scipy)."""

from __future__ import annotations

import numpy as np


def voxel(cloud, voxel_size):
    """f32[k, F]: the voxel means of ``cloud`` f32[D, F] at ``voxel_size`` metres (0: as is)."""
    if voxel_size == 0:
        return cloud
    from jaxgng.baselines.downsample import voxel_downsample

    down = voxel_downsample(cloud, voxel_size)
    if cloud.shape[1] == 6:  # a mean of colours in [0, 1] can round a hair past 1
        down[:, 3:] = np.clip(down[:, 3:], 0.0, 1.0)
    return down


def move(points, transform):
    """f32[D, F]: the xyz columns of ``points`` moved by the f64[4, 4] ``transform``."""
    points = np.asarray(points)
    out = points.astype(np.float32).copy()
    rotation, translation = transform[:3, :3], transform[:3, 3]
    out[:, :3] = (points[:, :3].astype(np.float64) @ rotation.T + translation).astype(np.float32)
    return out


def spacing(xyz):
    """The median distance from a point of f[D, 3] to its nearest other point."""
    from scipy.spatial import cKDTree

    distances, _ = cKDTree(xyz).query(xyz, k=2)
    return float(np.median(distances[:, 1]))


def report(progress, **event):
    """Call ``progress(event)`` when a progress callback is given."""
    if progress is not None:
        progress(event)
