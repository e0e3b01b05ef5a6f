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


def spatial_order(xyz, bits: int = 10) -> np.ndarray:
    """i64[n]: an order of the points f[n, 3] along a Z-order (Morton) curve of their bounding box.

    Neighbouring points come one after another, so KD-tree queries made in this order walk the
    same branches while they are in cache: 25-30 % faster for a 2 cm camera cloud than in the
    voxel grid's hash order (2026-12-24, commit 610f328, the 2-core CPU VM). A rigid move keeps
    neighbours neighbours, so the order of a view's points serves its moved copies too.
    """
    xyz = np.asarray(xyz, np.float64)
    if len(xyz) == 0:
        return np.zeros(0, np.int64)
    low = xyz.min(axis=0)
    extent = float(np.max(xyz.max(axis=0) - low))
    scale = ((1 << bits) - 1) / extent if extent > 0 else 0.0
    cells = np.floor((xyz - low) * scale).astype(np.uint64)
    key = np.zeros(len(xyz), np.uint64)
    for bit in range(bits):
        for axis in range(3):
            key |= ((cells[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(key, kind="stable")


def query_in_order(tree, xyz, order, **kwargs):
    """``tree.query(xyz, **kwargs)``, made in ``order`` (i64[n], e.g. ``spatial_order``) and
    returned in ``xyz``'s own order: the same ``(distances, indices)``, bit for bit, sooner."""
    distances, indices = tree.query(xyz[order], **kwargs)
    out_distances, out_indices = np.empty_like(distances), np.empty_like(indices)
    out_distances[order] = distances
    out_indices[order] = indices
    return out_distances, out_indices
