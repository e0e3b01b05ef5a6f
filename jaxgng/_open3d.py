"""The one place that loads Open3D, on first use, so that ``import jaxgng`` never needs it.

Open3D 0.20's wheel links ``libusb-1.0.so.0``, which a fresh machine lacks; the pip package
``libusb-package`` ships it, and loading it globally first lets ``import open3d`` resolve it.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools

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
