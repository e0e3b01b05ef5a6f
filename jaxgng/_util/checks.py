"""Input checks shared by every layer: one home for the checks of a point cloud."""

from __future__ import annotations

import warnings

import numpy as np

from jaxgng._util.open3d import as_points
from jaxgng._util.origin import is_far


def check_points(
    points, name: str = "points", *, min_points: int = 1, too_few: str = ""
) -> np.ndarray:
    """A cloud f[D, 3 | 6] (xyz in metres, rgb in [0, 1]) checked, as C-contiguous float32.

    Rows holding NaN or Inf are dropped with a warning. A float64 cloud whose mean lies 256 m
    or more from the origin comes back as float64, its coordinates as given and its colours
    rounded to float32, so that the caller can move it near the origin before the cast
    (``jaxgng._util.origin``). Takes numpy and jax arrays, lists and Open3D point clouds.

    Args:
      points: the cloud.
      name: what the caller calls it, in the messages.
      min_points: the fewest finite rows accepted.
      too_few: why, appended to the message when there are fewer.

    Raises:
      TypeError: non-float data.
      ValueError: wrong rank or width, colours outside [0, 1], too few points.
    """
    points = as_points(points)
    if isinstance(points, (list, tuple)):
        points = np.asarray(points)
    if not hasattr(points, "shape") or not hasattr(points, "dtype"):
        raise TypeError(f"{name} must be a numpy or jax array; got {type(points).__name__}")
    if points.ndim != 2 or points.shape[1] not in (3, 6):
        raise ValueError(
            f"{name} must be [D, 3] (xyz) or [D, 6] (xyz + rgb); got shape {tuple(points.shape)}"
        )
    if not np.issubdtype(np.dtype(points.dtype), np.floating):
        raise TypeError(
            f"{name} must hold floats (xyz in metres, rgb in [0, 1]); got "
            f"{points.dtype}: convert with points.astype(np.float32) (and rgb / 255)"
        )
    cloud = np.asarray(points, dtype=np.float32)
    # one reduction over the whole array first: a row-wise ``all`` costs 30x more (6 ms for a
    # depth frame) and is needed only when some value is not finite
    finite = np.isfinite(cloud)
    finite = np.ones(len(cloud), bool) if finite.all() else finite.all(axis=1)
    # Far float64 coordinates are kept as they are: the cast would round them (jaxgng._util.origin).
    wide = np.asarray(points, np.float64) if np.dtype(points.dtype).itemsize > 4 else None
    if wide is not None and not is_far(wide[:, :3] if finite.all() else wide[finite, :3]):
        wide = None
    if not finite.all():
        dropped = int((~finite).sum())
        warnings.warn(f"{name}: dropped {dropped} rows holding NaN or Inf", stacklevel=4)
        cloud = cloud[finite]
        wide = None if wide is None else wide[finite]
    if cloud.shape[1] == 6 and len(cloud):
        low, high = float(cloud[:, 3:].min()), float(cloud[:, 3:].max())
        if low < 0.0 or high > 1.0:
            hint = " (looks like 0-255: divide by 255)" if high > 1.0 else ""
            raise ValueError(f"{name}: colours must lie in [0, 1]; got [{low:g}, {high:g}]{hint}")
    if len(cloud) < min_points:
        why = f"; {too_few}" if too_few else f": at least {min_points} are needed"
        raise ValueError(f"{name}: {len(cloud)} points{why}")
    if wide is not None:
        wide = np.array(wide, np.float64, order="C")  # a copy: the caller's array is theirs
        wide[:, 3:] = cloud[:, 3:]
        return wide
    return np.ascontiguousarray(cloud)
