"""RGB-D frames: intrinsics, depth and colour images, back-projection to a coloured cloud.

Camera frames are OpenCV (x right, y down, z forward, metres), as the shared data's README says.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from jaxgng._util.open3d import open3d
from jaxgng.io.filecheck import check_image_file
from jaxgng.io.poses import _read_matrix

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: focal lengths and principal point in pixels, optional image size.

    Attributes:
      fx, fy: focal lengths in pixels (positive).
      cx, cy: principal point in pixels (column, row).
      width, height: image size in pixels, when known; then frames are checked against it.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def __post_init__(self):
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise TypeError(f"Intrinsics.{name} must be a number; got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"Intrinsics.{name} must be finite; got {value}")
            object.__setattr__(self, name, float(value))
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(
                f"focal lengths must be positive pixels; got fx={self.fx}, fy={self.fy} "
                "(a flipped axis is not supported: flip the image instead)"
            )
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"Intrinsics.{name} must be a positive int or None; got {value!r}")
            object.__setattr__(self, name, int(value))

    @property
    def matrix(self) -> np.ndarray:
        """f64[3, 3] the camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @classmethod
    def from_matrix(cls, matrix, width: int | None = None, height: int | None = None):
        """Intrinsics from a 3x3 camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        k = np.asarray(matrix, dtype=np.float64)
        if k.shape != (3, 3):
            raise ValueError(f"a camera matrix is 3x3; got shape {k.shape}")
        if not np.all(np.isfinite(k)):
            raise ValueError("the camera matrix holds NaN or infinite values")
        if not np.allclose(k[2], [0, 0, 1]) or abs(k[1, 0]) > 1e-9:
            raise ValueError(f"not a pinhole camera matrix (last row must be 0 0 1):\n{k}")
        if abs(k[0, 1]) > 1e-9:
            raise ValueError(f"camera matrices with skew (K[0, 1] = {k[0, 1]}) are not supported")
        return cls(k[0, 0], k[1, 1], k[0, 2], k[1, 2], width, height)

    @classmethod
    def from_file(cls, path, width: int | None = None, height: int | None = None):
        """Read a 7-Scenes / SUN3D ``camera-intrinsics.txt`` (a 3x3 matrix, whitespace separated).

        Args:
          path: the text file.
          width, height: the image size, if known (the file does not say).
        """
        path = Path(path)
        matrix = _read_matrix(path, "intrinsics", "3x3")
        try:
            return cls.from_matrix(matrix, width, height)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def to_open3d(self):
        """This camera as ``open3d.camera.PinholeCameraIntrinsic`` (needs width and height)."""
        if self.width is None or self.height is None:
            raise ValueError("Open3D needs the image size: give Intrinsics width and height")
        return open3d().camera.PinholeCameraIntrinsic(
            self.width, self.height, self.fx, self.fy, self.cx, self.cy
        )


# Missing depth, besides 0: the saturated 16-bit value (7-Scenes, Kinect SDK).
INVALID_DEPTH = 65535

# The slambook joinMap views (intrinsics stated only in the repository's joinMap.cpp).
SLAMBOOK_INTRINSICS = Intrinsics(518.0, 519.0, 325.5, 253.5, 640, 480)


def read_depth(path) -> np.ndarray:
    """A 16-bit depth image as u16[H, W] (raw sensor units, 0 and 65535 = invalid).

    Reads 16-bit PNG (7-Scenes, SUN3D) and binary P5 PGM with maxval > 255, whose samples are
    big-endian by the PGM standard (the slambook views).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such depth image: {path}")
    if path.stat().st_size == 0:
        raise ValueError(f"{path} is empty")
    suffix = path.suffix.lower()
    if suffix == ".pgm":
        depth = _read_pgm16(path)
    elif suffix == ".png":
        depth = _read_image(path)
        if depth.ndim != 2 or depth.dtype != np.uint16:
            raise ValueError(
                f"{path} is not a 16-bit single-channel depth PNG (got {depth.dtype} with shape "
                f"{depth.shape}); depth must be stored as uint16"
            )
    else:
        raise ValueError(f"unsupported depth format {suffix!r} for {path}: use 16-bit .png or .pgm")
    return depth


def _read_pgm16(path: Path) -> np.ndarray:
    data = path.read_bytes()
    if data[:2] != b"P5":
        raise ValueError(f"{path} is not a binary PGM (expected magic 'P5', got {data[:2]!r})")
    # Header: magic, width, height, maxval as ASCII tokens separated by whitespace and comments,
    # then exactly one whitespace byte before the samples.
    tokens, position = [], 2
    while len(tokens) < 3:
        while position < len(data) and data[position : position + 1].isspace():
            position += 1
        if data[position : position + 1] == b"#":
            while position < len(data) and data[position : position + 1] not in (b"\n", b"\r"):
                position += 1
            continue
        start = position
        while position < len(data) and data[position : position + 1].isdigit():
            position += 1
        if start == position:
            raise ValueError(f"{path}: broken PGM header")
        tokens.append(int(data[start:position]))
    width, height, maxval = tokens
    position += 1
    if maxval < 256:
        raise ValueError(f"{path} is an 8-bit PGM (maxval {maxval}); depth must be 16-bit")
    expected = width * height * 2
    samples = data[position : position + expected]
    if len(samples) != expected:
        raise ValueError(
            f"{path} is truncated: {len(samples)} bytes of samples; "
            f"{width}x{height} at 16 bits needs {expected}"
        )
    return np.frombuffer(samples, dtype=">u2").reshape(height, width).astype(np.uint16)


def _read_image(path: Path) -> np.ndarray:
    check_image_file(path)  # Open3D reads a cut PNG or JPEG with its missing rows blank
    loaded = open3d().io.read_image(str(path))
    image = None if loaded.is_empty() else np.asarray(loaded)
    if image is None or image.dtype == object or image.size == 0:
        raise ValueError(f"{path} is not an image Open3D can read (PNG or JPEG)")
    return image


def read_color(path) -> np.ndarray:
    """A colour image (PNG or JPEG) as f32[H, W, 3] in [0, 1]; grey is repeated, alpha dropped."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such colour image: {path}")
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"unsupported colour image format {path.suffix!r}: use .png or .jpg")
    image = _read_image(path)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"{path} is not an RGB image (shape {image.shape})")
    scale = 65535.0 if image.dtype == np.uint16 else 255.0
    return (image[:, :, :3].astype(np.float32) / np.float32(scale)).astype(np.float32)


def rgbd_to_cloud(
    color,
    depth,
    intrinsics: Intrinsics,
    *,
    depth_scale: float = 1000.0,
    depth_max: float | None = None,
    depth_min: float = 0.0,
    stride: int = 1,
) -> np.ndarray:
    """Back-project a depth image (and its colour) into a cloud in the camera frame.

    Pixel (u = column, v = row) with depth value d gives ``z = d / depth_scale``,
    ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy`` (OpenCV: x right, y down, z forward).
    Points come in row-major pixel order; invalid pixels and depths outside
    ``[depth_min, depth_max]`` are dropped. Invalid are ``d = 0`` and ``d = 65535``
    (``INVALID_DEPTH``, the saturated 16-bit value): 7-Scenes and the Kinect SDK mark missing
    depth with 65535 as well as 0 (RedKitchen frames 850-890 hold 400-3600 such pixels, which
    as depths would be points 65 m away), and no RGB-D sensor measures 65.535 m (at 1 mm units)
    or 13.1 m (at TUM's 1/5000 m).

    Args:
      color: f32[H, W, 3] in [0, 1] (u8[H, W, 3] is divided by 255), or None for xyz only.
      depth: u16[H, W] raw depth, 0 and 65535 = invalid.
      intrinsics: the depth camera (colour is assumed registered to depth).
      depth_scale: raw units per metre (1000 for millimetres).
      depth_max: drop points farther than this many metres (None keeps all).
      depth_min: drop points nearer than this many metres.
      stride: keep every ``stride``-th row and column (pixel coordinates stay those of the
        full image, so the geometry is unchanged, only sparser).

    Returns:
      f32[D, 6] (xyz + rgb) or f32[D, 3] when ``color`` is None; D may be 0.
    """
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics must be a jaxgng.io.Intrinsics; got {type(intrinsics)}")
    depth = np.asarray(depth)
    if depth.dtype != np.uint16:
        raise TypeError(
            f"depth must be uint16 raw sensor values (read it with read_depth); got {depth.dtype}"
        )
    if depth.ndim != 2:
        raise ValueError(f"depth must be [H, W]; got shape {depth.shape}")
    height, width = depth.shape
    if (intrinsics.width, intrinsics.height) != (None, None) and (
        intrinsics.width != width or intrinsics.height != height
    ):
        raise ValueError(
            f"depth is {width}x{height} but the intrinsics are for "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    if color is not None:
        color = np.asarray(color)
        if color.shape != (height, width, 3):
            raise ValueError(
                f"color must be [H, W, 3] matching depth {depth.shape}; got shape {color.shape}"
            )
        if color.dtype == np.uint8:
            color = color.astype(np.float32) / np.float32(255)
        elif not np.issubdtype(color.dtype, np.floating):
            raise TypeError(f"color must be floats in [0, 1] or uint8; got {color.dtype}")
        elif color.size and not (
            np.all(np.isfinite(color)) and color.min() >= 0 and color.max() <= 1
        ):
            raise ValueError("color must be finite and lie in [0, 1] (divide 8-bit images by 255)")
    if not (_is_number(depth_scale) and depth_scale > 0):
        raise ValueError(f"depth_scale must be a positive number (1000 for mm); got {depth_scale}")
    if not (_is_number(depth_min) and depth_min >= 0):
        raise ValueError(f"depth_min must be a finite number of metres >= 0; got {depth_min}")
    if depth_max is not None and not (_is_number(depth_max) and depth_max > depth_min):
        raise ValueError(f"depth_max must be None or > depth_min ({depth_min}); got {depth_max}")
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise ValueError(f"stride must be a positive int; got {stride!r}")

    rows = np.arange(0, height, stride)
    cols = np.arange(0, width, stride)
    sub = depth[np.ix_(rows, cols)]
    v_index, u_index = np.nonzero((sub != 0) & (sub != INVALID_DEPTH))
    z = sub[v_index, u_index].astype(np.float64) / depth_scale
    keep = z >= depth_min
    if depth_max is not None:
        keep &= z <= depth_max
    v_index, u_index, z = v_index[keep], u_index[keep], z[keep]
    v, u = rows[v_index], cols[u_index]
    x = (u - intrinsics.cx) * z / intrinsics.fx
    y = (v - intrinsics.cy) * z / intrinsics.fy
    xyz = np.stack([x, y, z], axis=1).astype(np.float32)
    if color is None:
        return xyz
    return np.concatenate([xyz, color[v, u].astype(np.float32)], axis=1)


def _is_number(value) -> bool:
    return (
        isinstance(value, (int, float, np.integer, np.floating))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def read_rgbd_frame(color_path, depth_path, intrinsics, **kw) -> np.ndarray:
    """Read one RGB-D frame and back-project it: f32[D, 6] in the camera frame.

    Args:
      color_path: colour image (PNG/JPEG), registered to the depth image.
      depth_path: 16-bit depth image (PNG or P5 PGM).
      intrinsics: an ``Intrinsics``, or the path of a ``camera-intrinsics.txt``.
      **kw: ``depth_scale``, ``depth_max``, ``depth_min``, ``stride`` of ``rgbd_to_cloud``.

    Raises:
      ValueError: when no pixel has a valid depth in range (an empty cloud is never returned).
    """
    if isinstance(intrinsics, (str, os.PathLike)):
        intrinsics = Intrinsics.from_file(intrinsics)
    depth = read_depth(depth_path)
    color = read_color(color_path)
    if color.shape[:2] != depth.shape:
        raise ValueError(
            f"colour {color_path} is {color.shape[1]}x{color.shape[0]} but depth {depth_path} is "
            f"{depth.shape[1]}x{depth.shape[0]}: resize the colour image to the depth image"
        )
    cloud = rgbd_to_cloud(color, depth, intrinsics, **kw)
    if len(cloud) == 0:
        raise ValueError(f"{depth_path} has no valid depth pixel in range; check the depth cuts")
    return cloud
