"""Small point-cloud helpers (numpy, scipy): voxel means, rigid moves, point spacing, and
KD-tree queries in a spatial order."""

from __future__ import annotations

import numpy as np

from jaxgng._util.open3d import point_array, to_point_cloud
from jaxgng._util.origin import is_far


def voxel_means(cloud, voxel_size) -> np.ndarray:
    """f32[k, F]: Open3D's ``voxel_down_sample`` (the mean of the points in each voxel) of a
    checked cloud f[D, 3 | 6]; a float64 cloud far from the origin is voxelised as float64
    (``jaxgng._util.origin``), any other as float32."""
    if not (
        isinstance(voxel_size, (int, float, np.floating))
        and np.isfinite(voxel_size)
        and voxel_size > 0
    ):
        raise ValueError(f"voxel_size must be a positive number of metres; got {voxel_size!r}")
    cloud = np.asarray(cloud)
    if not (cloud.dtype.itemsize > 4 and is_far(cloud[:, :3])):
        cloud = np.ascontiguousarray(cloud, dtype=np.float32)
    down = to_point_cloud(cloud).voxel_down_sample(float(voxel_size))
    return point_array(down, cloud.shape[1])


def voxel(cloud, voxel_size):
    """f32[k, F]: the voxel means of ``cloud`` f32[D, F] at ``voxel_size`` metres (0: as is)."""
    if voxel_size == 0:
        return cloud
    down = voxel_means(cloud, voxel_size)
    if cloud.shape[1] == 6:  # a mean of colours in [0, 1] can round a hair past 1
        down[:, 3:] = np.clip(down[:, 3:], 0.0, 1.0)
    return down


def transform_xyz(xyz, transform):
    """f[n, 3]: ``xyz`` moved by the rigid 4x4 ``transform`` (``x' = R x + t``, row vectors).

    The one home of this product: every caller computes it in the same order, so the same
    inputs give the same bits wherever a pose is applied.
    """
    return xyz @ transform[:3, :3].T + transform[:3, 3]


def move(points, transform):
    """f32[D, F]: the xyz columns of ``points`` moved by the f64[4, 4] ``transform``."""
    points = np.asarray(points)
    out = points.astype(np.float32).copy()
    out[:, :3] = transform_xyz(points[:, :3].astype(np.float64), transform).astype(np.float32)
    return out


def spacing(xyz):
    """The median distance from a point of f[D, 3] to its nearest other point."""
    from scipy.spatial import cKDTree

    distances, _ = cKDTree(xyz).query(xyz, k=2)
    return float(np.median(distances[:, 1]))


def query_in_order(tree, xyz, order, **kwargs):
    """``tree.query(xyz, **kwargs)``, made in ``order`` (i64[n], e.g. ``curves.host_z_order``) and
    returned in ``xyz``'s own order: the same ``(distances, indices)``, bit for bit, sooner."""
    distances, indices = tree.query(xyz[order], **kwargs)
    out_distances, out_indices = np.empty_like(distances), np.empty_like(indices)
    out_distances[order] = distances
    out_indices[order] = indices
    return out_distances, out_indices
