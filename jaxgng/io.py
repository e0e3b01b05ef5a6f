"""Files in and out: clouds, RGB-D frames, intrinsics, poses, saved maps, graph exports.

Conventions follow the shared data's README: camera frames are OpenCV (x right, y down,
z forward, metres); pose files hold camera-to-world matrices (``X_world = P @ X_cam``);
``*_gt.log`` blocks map the first frame (source) into the second (target).

Every writer here is atomic: it writes a temporary file beside the target and moves it into
place with ``os.replace``, so an interrupted write never leaves a broken or half-written file,
and it refuses to replace an existing file unless asked to (``overwrite=True``). The temporary
file is named ``.<name>.<random>.tmp<suffix>`` (``.map.npz.k3j9x2.tmp.npz`` for ``map.npz``);
only a process killed outright (``kill -9``, a power cut) can leave one behind, and the next
write to the same path deletes those no live writer holds (each writer holds a lock on its own).
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxgng._open3d import open3d
from jaxgng.filecheck import check_cloud_file, check_image_file
from jaxgng.state import GNGState

MAP_FORMAT = "jaxgng.map"
MAP_VERSION = 1
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzrgb", ".xyzn", ".pts")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


# --------------------------------------------------------------------------------------------
# Clouds


def read_cloud(path, *, colors: bool = True) -> np.ndarray:
    """A point cloud file as f32[D, 6] (xyz + rgb in [0, 1]) or f32[D, 3] when it has no colour.

    Rows holding NaN or Inf come back as the file stores them (``fit`` drops them with a
    warning; the command line too).

    Args:
      path: a .ply, .pcd, .xyz, .xyzrgb, .xyzn or .pts file.
      colors: keep the colours when the file has them.

    Raises:
      ValueError: the file is empty, truncated (fewer rows or bytes than its header promises;
        Open3D would read the missing rows as zeros), or not a cloud Open3D can read.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such cloud file: {path}")
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise ValueError(f"{path}: unknown cloud format; use one of {', '.join(CLOUD_SUFFIXES)}")
    check_cloud_file(path)
    cloud = open3d().io.read_point_cloud(str(path))
    xyz = np.asarray(cloud.points, dtype=np.float32)
    if len(xyz) == 0:
        raise ValueError(f"{path} holds no points (or is not a point cloud Open3D can read)")
    if colors and cloud.has_colors():
        return np.concatenate([xyz, np.asarray(cloud.colors, dtype=np.float32)], axis=1)
    return xyz


def write_cloud(path, cloud, *, overwrite: bool = False) -> Path:
    """Write f32[D, 3 | 6] (xyz, or xyz + rgb in [0, 1]) as a point cloud file, atomically.

    The format follows the suffix (.ply, .pcd, .xyz, ...; Open3D writes it). PLY and PCD store
    colours as 8-bit, so colours come back rounded to multiples of 1/255.

    Args:
      path: the file to write.
      cloud: f32[D, 3] or f32[D, 6].
      overwrite: replace an existing file.

    Returns:
      The path written.
    """
    path = Path(path)
    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise ValueError(
            f"cannot tell the cloud format of {path.name}: use one of {', '.join(CLOUD_SUFFIXES)}"
        )
    cloud = _check_cloud(cloud, "cloud")
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[:, :3].astype(np.float64)))
    if cloud.shape[1] == 6:
        pcd.colors = o3d.utility.Vector3dVector(cloud[:, 3:].astype(np.float64))

    def write(temporary: Path) -> None:
        if not o3d.io.write_point_cloud(str(temporary), pcd):
            raise OSError(f"Open3D could not write {path}")

    return _write_atomically(path, write, overwrite=overwrite)


def _check_cloud(cloud, name: str) -> np.ndarray:
    array = np.asarray(cloud)
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise ValueError(f"{name} must be [D, 3] or [D, 6] (xyz + rgb); got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise TypeError(f"{name} must hold floats (f32); got {array.dtype}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} holds NaN or infinite values; drop those points first")
    if array.shape[1] == 6 and array.size and (array[:, 3:].min() < 0 or array[:, 3:].max() > 1):
        raise ValueError(f"{name}'s colours must lie in [0, 1] (divide 8-bit colours by 255)")
    return array.astype(np.float32, copy=False)


# --------------------------------------------------------------------------------------------
# RGB-D frames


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
        if not path.is_file():
            raise FileNotFoundError(f"no such intrinsics file: {path}")
        try:
            matrix = np.loadtxt(_read_text(path), dtype=np.float64, ndmin=2)
        except ValueError as error:
            raise ValueError(f"{path} is not a 3x3 matrix of numbers ({error})") from None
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


# The slambook joinMap views (intrinsics stated only in the repository's joinMap.cpp).
SLAMBOOK_INTRINSICS = Intrinsics(518.0, 519.0, 325.5, 253.5, 640, 480)


def read_depth(path) -> np.ndarray:
    """A 16-bit depth image as u16[H, W] (raw sensor units, 0 = invalid).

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
    Points come in row-major pixel order; invalid pixels (d = 0) and depths outside
    ``[depth_min, depth_max]`` are dropped.

    Args:
      color: f32[H, W, 3] in [0, 1] (u8[H, W, 3] is divided by 255), or None for xyz only.
      depth: u16[H, W] raw depth, 0 = invalid.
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
    v_index, u_index = np.nonzero(sub)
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


# --------------------------------------------------------------------------------------------
# Poses


def _read_text(path: Path) -> list[str]:
    """The lines of a small text file; ValueError naming it when it is empty or not text."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path} is not a text file (a binary file given by mistake?)") from None
    if not text.strip():
        raise ValueError(f"{path} is empty")
    return text.splitlines()


def _check_transform(matrix: np.ndarray, where: str) -> np.ndarray:
    if matrix.shape != (4, 4):
        raise ValueError(f"{where}: a pose is a 4x4 matrix; got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"{where}: the pose holds NaN or infinite values")
    if not np.allclose(matrix[3], [0, 0, 0, 1], atol=1e-6):
        raise ValueError(f"{where}: the last row of a rigid transform must be 0 0 0 1")
    rotation = matrix[:3, :3]
    # 7-Scenes rotations deviate from orthonormal by up to 3e-4; anything far beyond is not a pose
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-2 or np.linalg.det(rotation) <= 0:
        raise ValueError(f"{where}: the upper-left 3x3 block is not a rotation")
    return matrix


def read_pose(path) -> np.ndarray:
    """A 7-Scenes / SUN3D ``*.pose.txt``: f64[4, 4] camera-to-world (``X_world = P @ X_cam``).

    The matrix is returned as stored (7-Scenes rotations are orthonormal only to about 3e-4:
    project onto SO(3) before measuring small rotation errors).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such pose file: {path}")
    try:
        matrix = np.loadtxt(_read_text(path), dtype=np.float64, ndmin=2)
    except ValueError as error:
        raise ValueError(f"{path} is not a 4x4 matrix of numbers ({error})") from None
    return _check_transform(matrix, str(path))


def read_gravity(path) -> np.ndarray:
    """A 7-Scenes ``gravity-direction.txt``: f64[3] unit vector along gravity, world frame.

    Up is its negative; in camera i's frame, gravity is ``P_i[:3, :3].T @ g``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such gravity file: {path}")
    try:
        gravity = np.loadtxt(_read_text(path), dtype=np.float64).reshape(-1)
    except ValueError as error:
        raise ValueError(f"{path} is not 3 numbers ({error})") from None
    if gravity.shape != (3,) or not np.all(np.isfinite(gravity)):
        raise ValueError(f"{path}: a gravity direction is 3 finite numbers; got {gravity.size}")
    norm = np.linalg.norm(gravity)
    if norm < 1e-6:
        raise ValueError(f"{path}: the gravity direction is the zero vector")
    return gravity / norm


def read_gt_log(path) -> list[tuple[int, int, np.ndarray]]:
    """A 3DMatch/Redwood ``*_gt.log``: blocks of ``a b n`` and a 4x4 matrix mapping a into b.

    Returns:
      A list of ``(a, b, f64[4, 4])`` with ``X_b = T @ X_a``, in file order.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    lines = [line.split() for line in _read_text(path) if line.strip()]
    if not lines or len(lines) % 5:
        raise ValueError(
            f"{path}: a .log file holds blocks of 5 lines (header 'a b n' + 4 matrix rows); "
            f"got {len(lines)} non-empty lines"
        )
    pairs = []
    for block in range(0, len(lines), 5):
        where = f"{path}, line block {block // 5 + 1}"
        header, rows = lines[block], lines[block + 1 : block + 5]
        try:
            a, b = int(header[0]), int(header[1])
            matrix = np.array([[float(value) for value in row] for row in rows], np.float64)
        except (ValueError, IndexError):
            raise ValueError(f"{where}: expected 'a b n' then 4 rows of 4 numbers") from None
        pairs.append((a, b, _check_transform(matrix, where)))
    return pairs


def read_slambook_poses(path) -> list[np.ndarray]:
    """slambook ``pose.txt``: one ``tx ty tz qx qy qz qw`` line per view, camera-to-world.

    Returns:
      A list of f64[4, 4] camera-to-world matrices, one per line (the quaternion normalised).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such pose file: {path}")
    poses = []
    for number, line in enumerate(_read_text(path), start=1):
        if not line.strip():
            continue
        try:
            values = np.array([float(value) for value in line.split()], np.float64)
        except ValueError:
            raise ValueError(f"{path}, line {number}: not numbers: {line!r}") from None
        if values.shape != (7,) or not np.all(np.isfinite(values)):
            raise ValueError(f"{path}, line {number}: expected 7 numbers tx ty tz qx qy qz qw")
        norm = np.linalg.norm(values[3:])
        if abs(norm - 1) > 1e-2:
            raise ValueError(f"{path}, line {number}: the quaternion has norm {norm:.4f}, not 1")
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_rotation(values[3:] / norm)
        pose[:3, 3] = values[:3]
        poses.append(pose)
    if not poses:
        raise ValueError(f"{path} holds no pose")
    return poses


def quaternion_to_rotation(quaternion) -> np.ndarray:
    """f64[3, 3] rotation of a unit quaternion given as ``(qx, qy, qz, qw)`` (Eigen's order)."""
    x, y, z, w = np.asarray(quaternion, np.float64)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# --------------------------------------------------------------------------------------------
# Maps


def save_map(path, state_or_nodes_edges, *, overwrite: bool = False, meta=None) -> Path:
    """Save a fitted map as ``.npz``, atomically, so that ``load_map`` gives it back bit for bit.

    Args:
      path: the ``.npz`` file to write; its folder must exist.
      state_or_nodes_edges: a ``GNGState`` (unbatched), or ``(nodes f32[m, F], edges i32[k, 2])``
        as from ``export_graph``; the latter is stored as a state of capacity m with every slot
        active, zero error, and the edges as a symmetric adjacency.
      overwrite: replace an existing file (otherwise FileExistsError).
      meta: an optional JSON-serialisable dict (seed, config, timings, ...) stored beside the
        map; numpy scalars and arrays are converted to Python numbers and lists.

    Returns:
      The path written.
    """
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise ValueError(f"a map file ends in .npz; got {path.name}")
    state = _as_state(state_or_nodes_edges)
    if meta is not None and not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict or None; got {type(meta).__name__}")
    try:
        meta_json = json.dumps({} if meta is None else meta, default=_jsonable)
    except (TypeError, ValueError) as error:
        raise TypeError(f"meta must be JSON-serialisable ({error})") from None
    arrays = {
        "format": np.array(MAP_FORMAT),
        "version": np.array(MAP_VERSION, np.int64),
        "meta_json": np.array(meta_json),
        **{field: np.asarray(getattr(state, field)) for field in _STATE_FIELDS},
    }
    return _write_atomically(path, lambda temporary: _write_npz(temporary, arrays), overwrite)


def load_map(path, *, return_meta: bool = False):
    """Load a map written by ``save_map``, checking that it is one.

    Args:
      path: the ``.npz`` file.
      return_meta: also return the ``meta`` dict stored with it.

    Returns:
      The ``GNGState`` (jax arrays, bit-identical to what was saved), or ``(state, meta)``.

    Raises:
      FileNotFoundError: no such file.
      ValueError: the file is not a readable jaxgng map, or its contents are inconsistent.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such map file: {path}")
    unreadable = (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError)
    try:
        archive = np.load(path, allow_pickle=False)
    except unreadable as error:
        raise ValueError(f"{path} is not a readable .npz map file ({error})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ValueError(f"{path} is a .npy array, not a jaxgng map (.npz)")
    try:
        with archive:
            contents = {name: archive[name] for name in archive.files}
    except unreadable as error:
        raise ValueError(f"{path} is not a readable .npz map file ({error})") from None
    if str(contents.get("format", "")) != MAP_FORMAT:
        raise ValueError(f"{path} is not a jaxgng map (no '{MAP_FORMAT}' format entry)")
    version = contents.get("version", np.array(-1))
    if version.shape != () or not np.issubdtype(version.dtype, np.integer):
        raise ValueError(f"{path} is a broken map: its version is {version!r}, not one integer")
    if int(version) != MAP_VERSION:
        raise ValueError(
            f"{path} is map format version {int(version)}; this jaxgng reads {MAP_VERSION}"
        )
    missing = [name for name in (*_STATE_FIELDS, "meta_json") if name not in contents]
    if missing:
        raise ValueError(f"{path} is a broken map: missing {', '.join(missing)}")
    try:
        _check_state_arrays(contents)
    except ValueError as error:
        raise ValueError(f"{path} is a broken map: {error}") from None
    try:
        meta = json.loads(str(contents["meta_json"]))
    except ValueError as error:
        raise ValueError(f"{path} is a broken map: its meta_json is not JSON ({error})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path} is a broken map: its meta is {type(meta).__name__}, not a dict")
    state = GNGState(**{field: jnp.asarray(contents[field]) for field in _STATE_FIELDS})
    return (state, meta) if return_meta else state


_STATE_FIELDS = ("weights", "error", "active", "edges", "fresh")


def _jsonable(value):
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _as_state(value) -> GNGState:
    if isinstance(value, GNGState):
        arrays = {field: np.asarray(getattr(value, field)) for field in _STATE_FIELDS}
        if arrays["weights"].ndim != 2:
            raise ValueError(
                f"save_map takes one network; this state has shape {arrays['weights'].shape} "
                "(a batch from fit_batch): save jaxgng.select(state, camera)"
            )
        _check_state_arrays(arrays)
        return value
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise TypeError(
            "save_map takes a GNGState or a (nodes, edges) pair as from export_graph; "
            f"got {type(value).__name__}"
        )
    nodes, edges = _check_graph(*value)
    m = len(nodes)
    adjacency = np.zeros((m, m), bool)
    adjacency[edges[:, 0], edges[:, 1]] = True
    adjacency |= adjacency.T
    return GNGState(
        weights=nodes,
        error=np.zeros(m, np.float32),
        active=np.ones(m, bool),
        edges=adjacency,
        fresh=np.zeros(m, bool),
    )


def _check_state_arrays(arrays: dict) -> None:
    weights = arrays["weights"]
    if weights.ndim != 2 or weights.shape[1] not in (3, 6) or weights.dtype != np.float32:
        raise ValueError(f"weights must be f32[M, 3 | 6]; got {weights.dtype}{list(weights.shape)}")
    m = weights.shape[0]
    expected = {"error": (np.float32, (m,)), "active": (np.bool_, (m,)), "fresh": (np.bool_, (m,))}
    expected["edges"] = (np.bool_, (m, m))
    for name, (dtype, shape) in expected.items():
        array = arrays[name]
        if array.dtype != dtype or array.shape != shape:
            raise ValueError(
                f"{name} must be {np.dtype(dtype).name}{list(shape)} for {m} node slots; "
                f"got {array.dtype}{list(array.shape)}"
            )
    if not (np.all(np.isfinite(weights)) and np.all(np.isfinite(arrays["error"]))):
        raise ValueError("weights or error hold NaN or infinite values")
    edges, active = arrays["edges"], arrays["active"]
    colours = weights[active, 3:]
    if colours.size and (colours.min() < 0 or colours.max() > 1):
        raise ValueError(
            f"node colours must lie in [0, 1]; got [{colours.min():g}, {colours.max():g}]"
        )
    if not np.array_equal(edges, edges.T) or np.any(np.diagonal(edges)):
        raise ValueError("edges must be symmetric with no self loops")
    if np.any(edges & ~(active[:, None] & active[None, :])):
        raise ValueError("an edge touches an inactive node slot")


def _check_graph(nodes, edges) -> tuple[np.ndarray, np.ndarray]:
    nodes = _check_cloud(nodes, "nodes")
    edges = np.asarray(edges)
    if edges.size == 0:
        edges = np.zeros((0, 2), np.int32)
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"edges must be [k, 2] node index pairs; got shape {edges.shape}")
    if not np.issubdtype(edges.dtype, np.integer):
        raise TypeError(f"edges must hold integer node indices; got {edges.dtype}")
    if edges.size and (edges.min() < 0 or edges.max() >= len(nodes)):
        raise ValueError(f"edges index nodes outside 0..{len(nodes) - 1}")
    if np.any(edges[:, 0] == edges[:, 1]):
        raise ValueError("edges hold a self loop (i, i)")
    return nodes, edges.astype(np.int32)


def write_json(path, data, *, overwrite: bool = False) -> Path:
    """Write ``data`` as indented JSON (extrinsics, summaries), atomically.

    numpy scalars and arrays become numbers and nested lists, dataclasses dicts, paths strings.

    Returns:
      The path written.
    """
    path = Path(path)
    try:
        text = json.dumps(data, indent=2, default=_jsonable, allow_nan=False) + "\n"
    except (TypeError, ValueError) as error:
        raise TypeError(f"cannot write {path.name} as JSON ({error})") from None
    return _write_atomically(path, lambda temporary: temporary.write_text(text), overwrite)


def _write_npz(path: Path, arrays: dict) -> None:
    with open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def export_graph_ply(path, nodes, edges, *, overwrite: bool = False) -> Path:
    """Write a graph as a binary PLY: a vertex element (x, y, z [, red, green, blue]) and an edge
    element (vertex1, vertex2), as Open3D's ``read_line_set`` and MeshLab read it.

    Args:
      path: the ``.ply`` file to write.
      nodes: f32[m, 3 | 6] node positions (and colours in [0, 1]).
      edges: i32[k, 2] node index pairs.
      overwrite: replace an existing file.

    Returns:
      The path written.
    """
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise ValueError(f"a graph export ends in .ply; got {path.name}")
    nodes, edges = _check_graph(nodes, edges)
    colored = nodes.shape[1] == 6
    vertex_type = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colored:
        vertex_type += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.zeros(len(nodes), dtype=vertex_type)
    for axis, name in enumerate("xyz"):
        vertices[name] = nodes[:, axis]
    if colored:
        rgb = np.round(nodes[:, 3:] * 255).astype(np.uint8)
        for channel, name in enumerate(("red", "green", "blue")):
            vertices[name] = rgb[:, channel]
    lines = np.zeros(len(edges), dtype=[("vertex1", "<i4"), ("vertex2", "<i4")])
    lines["vertex1"], lines["vertex2"] = edges[:, 0], edges[:, 1]
    properties = "".join(f"property float {name}\n" for name in "xyz")
    if colored:
        properties += "".join(f"property uchar {name}\n" for name in ("red", "green", "blue"))
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment jaxgng topological map\n"
        f"element vertex {len(nodes)}\n{properties}"
        f"element edge {len(edges)}\nproperty int vertex1\nproperty int vertex2\nend_header\n"
    )

    def write(temporary: Path) -> None:
        with open(temporary, "wb") as handle:
            handle.write(header.encode("ascii"))
            handle.write(vertices.tobytes())
            handle.write(lines.tobytes())

    return _write_atomically(path, write, overwrite=overwrite)


def graph_to_lineset(nodes, edges):
    """A graph as ``open3d.geometry.LineSet``; each line coloured by its end nodes' mean colour.

    Args:
      nodes: f32[m, 3 | 6].
      edges: i32[k, 2].
    """
    nodes, edges = _check_graph(nodes, edges)
    o3d = open3d()
    lineset = o3d.geometry.LineSet(
        o3d.utility.Vector3dVector(nodes[:, :3].astype(np.float64)),
        o3d.utility.Vector2iVector(edges.astype(np.int32)),
    )
    if nodes.shape[1] == 6 and len(edges):
        colours = 0.5 * (nodes[edges[:, 0], 3:] + nodes[edges[:, 1], 3:])
        lineset.colors = o3d.utility.Vector3dVector(colours.astype(np.float64))
    return lineset


# --------------------------------------------------------------------------------------------
# Atomic writes


def _write_atomically(path: Path, write: Callable[[Path], None], overwrite: bool) -> Path:
    """Run ``write(temporary)`` on a temporary file beside ``path``, then move it into place."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"the folder {path.parent} does not exist; create it first")
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a file")
    if path.exists() and not overwrite:
        raise _exists(path)
    _remove_abandoned_temporaries(path)
    # same folder, so the final rename stays on one file system and is atomic; the same suffix,
    # because some writers (Open3D) choose the format by it
    handle, name = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    _lock(handle)  # held until closed: marks the temporary file as in use
    temporary = Path(name)
    try:
        # mkstemp makes the file private (0600); give it the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        write(temporary)
        with open(temporary, "rb+") as written:
            os.fsync(written.fileno())
        if overwrite:
            os.replace(temporary, path)
        else:
            _move_without_replacing(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        raise
    finally:
        os.close(handle)
    return path


class _OutputExists(FileExistsError):
    """FileExistsError with ``filename`` set (the command line names its --force with it)."""

    def __str__(self):  # OSError would print "[Errno None] None: <filename>"
        return self.args[0]


def _exists(path: Path) -> FileExistsError:
    error = _OutputExists(f"{path} exists; pass overwrite=True to replace it")
    error.filename = str(path)
    return error


def _lock(handle: int, blocking: bool = True) -> bool:
    """An exclusive advisory lock on an open file; False when another process holds one."""
    try:
        import fcntl
    except ImportError:  # no advisory locks (Windows): temporaries are then never cleaned
        return not blocking
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except OSError:
        return False
    return True


def _remove_abandoned_temporaries(path: Path) -> None:
    """Delete ``.<name>.*.tmp<suffix>`` beside ``path`` left by writers that were killed."""
    pattern = f".{glob.escape(path.name)}.*.tmp{glob.escape(path.suffix)}"
    for name in glob.glob(pattern, root_dir=path.parent):  # the leading dot matches hidden names
        leftover = path.parent / name
        try:
            handle = os.open(leftover, os.O_RDWR)
        except OSError:  # gone meanwhile, or not ours to touch
            continue
        try:
            if _lock(handle, blocking=False):  # no live writer holds it
                leftover.unlink(missing_ok=True)
        finally:
            os.close(handle)


def _move_without_replacing(temporary: Path, path: Path) -> None:
    # a hard link fails if the target appeared meanwhile, which os.replace would silently clobber
    try:
        os.link(temporary, path)
    except FileExistsError:
        raise _exists(path) from None
    except OSError:  # file systems without hard links
        if path.exists():
            raise _exists(path) from None
        os.replace(temporary, path)
        return
    temporary.unlink()
