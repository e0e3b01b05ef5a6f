"""A Kinect-like noise model for clean depth images (the augmented ICL-NUIM simulator).

Rendered depth (ICL-NUIM, a raycast of a mesh, ``jaxgng.scenes.synthetic.render_rgbd`` without
noise) is exact, so registration on it looks better than on a sensor. ``add_kinect_noise`` turns
such an image into a structured-light-like one with the published model of Choi, Zhou and Koltun
(CVPR 2015, the augmented ICL-NUIM data), per measurement:

1. the sensor measures on a ``subsample`` x ``subsample`` coarser grid: one value per block of
   pixels, written to every pixel of the block (a Kinect v1's depth is about 320 x 240);
2. it reads the clean depth at the block's first pixel moved by N(0, ``jitter_px``^2) pixels in x
   and in y, bilinearly between the four pixels around that position (no value when one of the
   four has none: the holes and edges of a sensor);
3. it converts to disparity ``d = baseline_focal / z`` (z in metres), adds N(0,
   ``disparity_sigma``^2), rounds to a multiple of ``disparity_step`` and converts back:
   ``z' = baseline_focal / (round((d + n) / step) step)``.

Step 3 alone gives depth steps of ``z^2 step / baseline_focal``: 3.6 mm at 1 m, 14 mm at 2 m, 32 mm
at 3 m. The published simulator also applies a per-pixel low-frequency distortion read from a
calibrated model file, which is not public; it is left out (the README of
``shared/data/iclnuim_livingroom1`` describes the model). Every draw comes from
``numpy.random.default_rng(seed)``: the same seed gives the same image.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxgng.io.rgbd import INVALID_DEPTH


@dataclasses.dataclass(frozen=True)
class KinectNoise:
    """The parameters of ``add_kinect_noise`` (defaults: the published values).

    Attributes:
      jitter_px: standard deviation (pixels) of the lookup position, in x and in y.
      subsample: the sensor's grid: one measurement per ``subsample`` x ``subsample`` block.
      baseline_focal: the disparity constant (baseline x focal length): ``d = baseline_focal / z``
        with z in metres.
      disparity_sigma: standard deviation of the additive disparity noise.
      disparity_step: the quantisation step of the disparity.
    """

    jitter_px: float = 0.25
    subsample: int = 2
    baseline_focal: float = 35.130
    disparity_sigma: float = 1.0 / 36.0
    disparity_step: float = 1.0 / 8.0

    def __post_init__(self):
        for name in ("jitter_px", "disparity_sigma"):
            value = getattr(self, name)
            if not (_is_number(value) and value >= 0):
                raise ValueError(f"KinectNoise.{name} must be a finite number >= 0; got {value!r}")
        for name in ("baseline_focal", "disparity_step"):
            value = getattr(self, name)
            if not (_is_number(value) and value > 0):
                raise ValueError(f"KinectNoise.{name} must be a positive number; got {value!r}")
        if not (
            isinstance(self.subsample, (int, np.integer))
            and not isinstance(self.subsample, bool)
            and self.subsample >= 1
        ):
            raise ValueError(f"KinectNoise.subsample must be an int >= 1; got {self.subsample!r}")


def add_kinect_noise(
    depth,
    *,
    seed: int = 0,
    noise: KinectNoise | None = None,
    depth_scale: float = 1000.0,
) -> np.ndarray:
    """A sensor-like copy of a clean depth image (see the module docstring for the model).

    Args:
      depth: u16[H, W] clean depth in raw units, 0 (and 65535) = no depth, H, W >= 2.
      seed: integer seed of the draws.
      noise: a ``KinectNoise`` (default ``KinectNoise()``, the published values).
      depth_scale: raw units per metre (1000 for millimetres, as ``rgbd_to_cloud`` takes it).

    Returns:
      u16[H, W] noisy depth in the same units; 0 where the sensor gives no depth.

    Raises:
      TypeError / ValueError naming the fix: depth not a 2-D uint16 image, a bad seed or scale.
    """
    noise = KinectNoise() if noise is None else noise
    if not isinstance(noise, KinectNoise):
        raise TypeError(f"noise must be a jaxgng.scenes.depth_noise.KinectNoise; got {noise!r}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise TypeError(f"seed must be an int; got {type(seed).__name__}")
    if not (_is_number(depth_scale) and depth_scale > 0):
        raise ValueError(f"depth_scale must be a positive number (1000 for mm); got {depth_scale}")
    depth = np.asarray(depth)
    if depth.dtype != np.uint16:
        raise TypeError(
            f"depth must be a uint16 raw depth image (jaxgng.io.read_depth); got {depth.dtype}"
        )
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise ValueError(f"depth must be an [H, W] image with H, W >= 2; got shape {depth.shape}")
    height, width = depth.shape
    rng = np.random.default_rng(int(seed))
    metres = np.where(depth == INVALID_DEPTH, 0, depth).astype(np.float64) / depth_scale

    step = int(noise.subsample)
    rows, cols = np.meshgrid(
        np.arange(0, height, step, dtype=np.float64),
        np.arange(0, width, step, dtype=np.float64),
        indexing="ij",
    )
    v = np.clip(rows + noise.jitter_px * rng.standard_normal(rows.shape), 0, height - 1)
    u = np.clip(cols + noise.jitter_px * rng.standard_normal(cols.shape), 0, width - 1)
    v0 = np.minimum(np.floor(v).astype(np.int64), height - 2)
    u0 = np.minimum(np.floor(u).astype(np.int64), width - 2)
    fv, fu = v - v0, u - u0
    corners = (metres[v0, u0], metres[v0, u0 + 1], metres[v0 + 1, u0], metres[v0 + 1, u0 + 1])
    valid = np.all([corner > 0 for corner in corners], axis=0)
    z = (1 - fv) * ((1 - fu) * corners[0] + fu * corners[1]) + fv * (
        (1 - fu) * corners[2] + fu * corners[3]
    )

    disparity = noise.baseline_focal / np.where(valid, z, 1.0)
    disparity = disparity + noise.disparity_sigma * rng.standard_normal(disparity.shape)
    level = np.round(disparity / noise.disparity_step) * noise.disparity_step
    valid &= level > 0
    noisy = np.where(valid, noise.baseline_focal / np.where(valid, level, 1.0), 0.0)

    blocks = np.repeat(np.repeat(noisy, step, axis=0), step, axis=1)[:height, :width]
    raw = np.round(blocks * depth_scale)
    # a depth beyond the 16-bit range is no measurement, not a wrapped-around one
    return np.where((raw > 0) & (raw < INVALID_DEPTH), raw, 0).astype(np.uint16)


def _is_number(value) -> bool:
    return (
        isinstance(value, (int, float, np.integer, np.floating))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )
