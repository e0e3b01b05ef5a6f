"""The length unit of a cloud: jaxgng works in metres, and a cloud in millimetres is 1000x a room.

Every distance in jaxgng (voxel sizes, registration and refinement distances, the walkable floor's
band) is in metres, so a cloud in millimetres or centimetres calibrates to garbage without any
error. ``guess_units`` tells from a cloud's size: an RGB-D view or a room scan in metres spans
at most some tens of metres, while the same room in millimetres spans thousands of units.
``jaxgng calibrate`` refuses such a cloud before any fit (``--units`` converts it, or says it
really is metres).
"""

from __future__ import annotations

import numpy as np

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
# the widest robust extent taken for metres (a large hall, a building floor seen by LiDAR)
METRES_UP_TO = 100.0
# the narrowest extent in metres a calibration cloud can have after a conversion the user asked
METRES_FROM = 0.05
TYPICAL_M = 5.0  # a room: the size a guess aims for


def cloud_extent(xyz) -> float:
    """The robust size of a cloud: the largest span, over x, y and z, of its 1st-99th percentile
    (stray far points and NaN rows do not count), in the cloud's own units.

    Args:
      xyz: f[D, 3 | 6] points (xyz first).
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise ValueError(f"points must be [D, 3] or [D, 6]; got shape {xyz.shape}")
    xyz = xyz[:, :3].astype(np.float64)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) == 0:
        return 0.0
    low, high = np.percentile(xyz, [1.0, 99.0], axis=0)
    return float((high - low).max())


def guess_units(xyz) -> str:
    """``"m"`` when the cloud's extent (``cloud_extent``) is at most ``METRES_UP_TO``; else the
    unit of ``"cm"`` and ``"mm"`` that makes it closest to a room (5 m)."""
    extent = cloud_extent(xyz)
    if extent <= METRES_UP_TO:
        return "m"
    return min(("cm", "mm"), key=lambda unit: abs(np.log(extent * UNITS[unit] / TYPICAL_M)))


def to_metres(cloud, units: str) -> np.ndarray:
    """``cloud`` f32[D, 3 | 6] with its xyz converted from ``units`` (``"m"``, ``"cm"``, ``"mm"``)
    to metres; colours unchanged."""
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}; got {units!r}")
    cloud = np.asarray(cloud)
    if units == "m":
        return cloud
    out = cloud.astype(np.float32, copy=True)
    out[:, :3] = (cloud[:, :3].astype(np.float64) * UNITS[units]).astype(np.float32)
    return out
