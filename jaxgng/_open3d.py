"""The one place that loads Open3D, on first use, so that ``import jaxgng`` never needs it.

Open3D 0.20's wheel links ``libusb-1.0.so.0``, which a fresh machine lacks; the pip package
``libusb-package`` ships it, and loading it globally first lets ``import open3d`` resolve it.
"""

from __future__ import annotations

import ctypes
import functools
import sys

import numpy as np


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


def is_point_cloud(value) -> bool:
    """Whether ``value`` is an ``open3d.geometry.PointCloud``, without importing Open3D.

    A user who holds a PointCloud has imported Open3D already, so looking in ``sys.modules``
    is enough; everyone else never pays for loading it.
    """
    o3d = sys.modules.get("open3d")
    return o3d is not None and isinstance(value, o3d.geometry.PointCloud)


def as_points(value):
    """``value`` as f32[D, 3] (or f32[D, 6] with its colours) when it is an Open3D PointCloud.

    Anything else is returned unchanged for the caller's own checks.
    """
    if not is_point_cloud(value):
        return value
    xyz = np.asarray(value.points, dtype=np.float32)
    if value.has_colors():
        return np.concatenate([xyz, np.asarray(value.colors, dtype=np.float32)], axis=1)
    return xyz
