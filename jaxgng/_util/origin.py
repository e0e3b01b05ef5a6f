"""Clouds far from the origin: fitted and searched near their mean, restored in float64.

Every fit and search computes in float32, whose 24 significant bits space representable
coordinates 7.8 mm apart at 1e5 m and 0.5 m apart at 4.5e6 m (a UTM northing): survey, LiDAR
and GIS clouds lose their detail in the cast, and learning steps smaller than that spacing are
lost. So a cloud whose mean lies ``NEAR`` or more from the origin is moved, in float64, by its
mean rounded to whole metres (``choose_origin``) before the cast, fitted there, and its nodes are
moved back in float64 (``restore``); the map keeps the shift as ``GNGState.origin``.

Why whole metres, and why only far clouds:

* A cloud within ``NEAR`` of the origin is not moved at all, so every map of such a cloud (rooms,
  depth frames, local scans) is the one jaxgng always made, bit for bit. At 256 m float32 still
  resolves 31 um: a 7-Scenes frame (frame-000000, seed 0, 2000 nodes, QE 1.87 cm) moved 256 m
  out fitted at 1.003x its QE at the origin, 1.005x at 1024 and 4096 m, 1.10x at 16384 m and
  2.46x at 1e5 m when fitted unshifted (2026-12-20, commit f29eafb, the 2-core CPU VM).
* The shift is a whole number of metres, exact in float32 and float64 (to the nearest float32
  beyond 2^24 m), so subtracting it from float64 or float32 coordinates is exact wherever the
  difference is representable, and a cloud moved by whole metres (1e4, 1e6, a UTM offset) is
  fitted on the same float32 numbers, hence to the same map, as long as its rounded mean moves
  with it. Its nodes are then the same up to the float32 rounding of their positions.
  The float64 mean itself would move every cloud, the ones near the origin included.
* A continued fit (``fit(..., init=state)``) keeps its map's origin while the new cloud's mean
  stays within ``NEAR`` of it, so a carried map's nodes are never moved; a cloud farther away
  moves the map to the new cloud's own origin.
"""

from __future__ import annotations

import numpy as np

# A cloud whose mean lies this far from the origin (in any coordinate, metres) or farther is
# fitted about its mean rounded to whole metres.
NEAR = 256.0
F32_MAX = float(np.finfo(np.float32).max)


def choose_origin(xyz, current=None) -> np.ndarray | None:
    """The f64[3] shift to fit ``xyz`` about, or None to fit it where it is.

    Args:
      xyz: f[N, 3] finite coordinates (float32 or float64), N >= 1.
      current: f64[3] the origin of the map being continued, or None (the input's own frame).

    Returns:
      ``current`` while the mean of ``xyz`` lies within ``NEAR`` of it (of the origin when
      None) in every coordinate; else None when the mean lies within ``NEAR`` of the origin,
      else the mean rounded to whole metres (the nearest float32 beyond 2^24 m), exact in
      float32.

    Raises:
      ValueError: the mean lies beyond float32's range (3.4e38 m).
    """
    mean = np.mean(xyz, axis=0, dtype=np.float64)
    if current is not None and np.max(np.abs(mean - np.asarray(current, np.float64))) < NEAR:
        return current
    if np.max(np.abs(mean)) < NEAR:
        return None
    with np.errstate(over="ignore"):
        origin = np.round(mean).astype(np.float32)
    if not np.all(np.isfinite(origin)):
        raise ValueError(
            f"the points' mean {mean.tolist()} lies beyond float32's range (3.4e38 m): "
            "convert them to metres (or another unit) first"
        )
    return origin.astype(np.float64)


def shift(points, origin) -> np.ndarray:
    """f32[N, F]: ``points`` (f[N, F], xyz first) with ``origin`` subtracted in float64, C order.

    None leaves the values as they are (cast to float32, as a fit always did).
    """
    if origin is None:
        return np.ascontiguousarray(points, dtype=np.float32)
    out = np.empty(np.shape(points), np.float32)
    out[:, :3] = np.asarray(points[:, :3], np.float64) - np.asarray(origin, np.float64)
    out[:, 3:] = points[:, 3:]
    return out


def restore(nodes, origin) -> np.ndarray:
    """``nodes`` f32[m, F] moved back by ``origin``: f64[m, F]; unchanged when it is None."""
    if origin is None:
        return nodes
    out = np.asarray(nodes, np.float64).copy()
    out[:, :3] += np.asarray(origin, np.float64)
    return out


def state_origin(state) -> np.ndarray | None:
    """f64[..., 3], the origin of a ``GNGState`` (one map or a batch), or None when it has none
    (or only zeros, as the near cameras of a ``fit_batch`` have)."""
    origin = getattr(state, "origin", None)
    if origin is None:
        return None
    origin = np.asarray(origin, np.float64)
    return origin if np.any(origin) else None


def is_far(xyz) -> bool:
    """Whether ``choose_origin`` moves f[N, 3] ``xyz`` (its finite rows; False without any)."""
    xyz = np.asarray(xyz)
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():
        xyz = xyz[finite]
    if not len(xyz):
        return False
    try:
        return choose_origin(xyz) is not None
    except ValueError:  # beyond float32's range: far, and the fit says so
        return True


def rebase(weights, active, old, new) -> np.ndarray:
    """f32[M, F] map ``weights`` about origin ``old`` re-expressed about ``new`` (either None).

    Only the ``active`` rows move: free slots keep their zeros.
    """
    old = np.zeros(3) if old is None else np.asarray(old, np.float64)
    new = np.zeros(3) if new is None else np.asarray(new, np.float64)
    weights = np.array(weights, np.float32)
    if np.array_equal(old, new):
        return weights
    rows = np.asarray(active, bool)
    weights[rows, :3] = (weights[rows, :3].astype(np.float64) + (old - new)).astype(np.float32)
    return weights
