"""The one place that loads Open3D, on first use, so that ``import jaxgng`` never needs it.

Open3D 0.20's wheel links ``libusb-1.0.so.0``, which a fresh machine lacks; the pip package
``libusb-package`` ships it, and loading it globally first lets ``import open3d`` resolve it.
``import jaxgng`` does that (without importing Open3D, or even ``libusb_package``: a file
lookup and a ``dlopen``, well under a millisecond), so that a user's own ``import open3d``
after ``import jaxgng`` works on a fresh machine too.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import importlib.util
import os
import sys

import numpy as np

from jaxgng._util.origin import is_far

_LIBUSB = {"darwin": "libusb-1.0.dylib", "win32": "libusb-1.0.dll"}.get(
    sys.platform, "libusb-1.0.so"
)


def _preload_libusb() -> bool:
    """Load the libusb that ``libusb-package`` bundles with ``RTLD_GLOBAL``, so that Open3D's
    extension finds it; False when the package (or its library file) is not there."""
    try:
        spec = importlib.util.find_spec("libusb_package")
    except (ImportError, ValueError):
        return False
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = os.path.join(folder, _LIBUSB)
        if os.path.isfile(path):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            except OSError:  # a broken or foreign library file: Open3D's import will say so
                return False
            return True
    return False


_preload_libusb()


@functools.cache
def open3d():
    """The ``open3d`` module, with libusb preloaded and Open3D's console quieted."""
    try:
        import libusb_package

        path = libusb_package.get_library_path()
        if path is not None:
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    except ImportError:  # a system libusb may still be there
        pass
    try:
        import open3d as o3d
    except OSError as error:
        raise ImportError(
            f"open3d failed to load ({error}); install the libusb-package pip package"
        ) from error
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


@contextlib.contextmanager
def open3d_threads(threads: int | None):
    """Run a block with Open3D limited to ``threads`` OpenMP threads (None: leave it as is).

    Open3D's parallel reductions (normals, Colored ICP) and its RANSAC sampler make results
    depend on thread timing; one thread makes them bit-identical run to run. The setting is
    process-wide while the block runs, and restored afterwards.
    """
    if threads is None:
        yield
        return
    if not (isinstance(threads, (int, np.integer)) and not isinstance(threads, bool)):
        raise ValueError(f"threads must be a positive integer or None; got {threads!r}")
    if threads < 1:
        raise ValueError(f"threads must be a positive integer or None; got {threads!r}")
    o3d = open3d()
    previous = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(int(threads))
    try:
        yield
    finally:
        o3d.utility.set_max_threads(previous)


def is_point_cloud(value) -> bool:
    """Whether ``value`` is an ``open3d.geometry.PointCloud``, without importing Open3D.

    A user who holds a PointCloud has imported Open3D already, so looking in ``sys.modules``
    is enough; everyone else never pays for loading it.
    """
    o3d = sys.modules.get("open3d")
    return o3d is not None and isinstance(value, o3d.geometry.PointCloud)


def as_points(value):
    """``value`` as f32[D, 3] (or f32[D, 6] with its colours) when it is an Open3D PointCloud.

    A cloud whose mean lies 256 m or more from the origin comes back as float64, as Open3D
    holds it, so that it keeps its detail until ``fit`` or ``assign`` moves it near the origin
    (``jaxgng._util.origin``). Anything else is returned unchanged for the caller's own checks.

    Raises:
      ValueError: the cloud holds colours, but not one per point (Open3D's ``has_colors``
        is then False, and the colours would be dropped without a word).
    """
    if not is_point_cloud(value):
        return value
    xyz = np.asarray(value.points, dtype=np.float64).reshape(-1, 3)
    n_colours = len(value.colors)
    if n_colours and n_colours != len(xyz):
        raise ValueError(
            f"the Open3D PointCloud holds {n_colours} colours for {len(xyz)} points: give one "
            "colour per point (cloud.colors = open3d.utility.Vector3dVector(rgb), rgb [D, 3] in "
            "[0, 1]) or none (cloud.colors = open3d.utility.Vector3dVector())"
        )
    if n_colours:
        rgb = np.asarray(value.colors, dtype=np.float64).reshape(-1, 3)
        xyz = np.concatenate([xyz, rgb], axis=1)
    return xyz if is_far(xyz[:, :3]) else xyz.astype(np.float32)


def to_point_cloud(points, normals=None):
    """An Open3D PointCloud of f[n, 3 | 6] points (colours if given), f[n, 3] normals."""
    o3d = open3d()
    points = np.asarray(points)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points[:, :3], np.float64))
    if np.shape(points)[1] == 6:
        cloud.colors = o3d.utility.Vector3dVector(np.ascontiguousarray(points[:, 3:6], np.float64))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, np.float64))
    return cloud


def point_array(cloud, n_features: int) -> np.ndarray:
    """f32[n, 3 | 6]: an Open3D PointCloud's points (and colours when ``n_features`` is 6)."""
    xyz = np.asarray(cloud.points, dtype=np.float32)
    if n_features == 6:
        return np.concatenate([xyz, np.asarray(cloud.colors, dtype=np.float32)], axis=1)
    return xyz
