"""Calibrations in the formats robots and pipelines read: ROS 2, URDF, OpenCV, Kalibr, Open3D.

``write_exports(result, folder)`` writes every format of a ``MultiViewResult`` (or the ones named
in ``formats``); each format also has its own writer, taking a ``CameraRig`` (``camera_rig``):

=========  ==========================================  ============================================
format     files                                       read back with
=========  ==========================================  ============================================
``ros2``   ``tf_static.yaml``, ``tf_static.launch.py``  any YAML reader; ``ros2 launch`` (tf2_ros)
``urdf``   ``cameras.urdf``                            urdfdom / ``xml.etree``; xacro ``include``
``opencv`` ``extrinsics_opencv.yml``                   ``cv2.FileStorage``
``kalibr`` ``camchain.yaml``                           Kalibr's camchain reader, any YAML reader
``open3d`` ``trajectory.json``, ``trajectory.log``     ``open3d.io.read_pinhole_camera_trajectory``
=========  ==========================================  ============================================

Conventions, the same in every file and stated in each:

- **Parent frame.** One frame holds every camera: the reference camera's own frame (named after
  it), or, when ``world`` is given (``jaxgng calibrate --world floor``), a gravity-aligned world
  frame named ``world`` (z up, origin on the floor under the reference camera, x along the
  reference camera's view direction on the floor; ``jaxgng.analysis.walkable.floor_frame``). Either
  name can be replaced (``reference_frame``).
- **Direction.** Each camera's transform maps camera -> parent: ``X_parent = T @ X_camera``, i.e.
  ``X_parent = R X_camera + t``; ``t`` is the camera centre in the parent frame. This is what
  tf2 (a transform from ``frame_id`` to ``child_frame_id`` is the child's pose in the parent),
  URDF joint origins and Kalibr/Open3D camera-to-world poses mean. Exceptions, spelled out where
  they occur: Kalibr's ``T_cn_cnm1`` maps camera n-1 -> camera n (``X_cn = T X_cnm1``) in the
  order the cameras are listed, and Open3D's ``PinholeCameraTrajectory`` stores ``extrinsic`` =
  parent -> camera (the inverse), as its TSDF integration wants.
- **Units.** Metres, radians.
- **Rotations.** Quaternions in (x, y, z, w) order, normalised, with ``w >= 0`` (ROS, Eigen's
  ``coeffs()``, scipy's ``as_quat()``); none of these files holds the (w, x, y, z) order that
  Eigen's constructor and Open3D's ``get_rotation_matrix_from_quaternion`` take (swap the last
  element to the front for those). URDF ``rpy`` is
  fixed-axis roll-pitch-yaw: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``; at pitch = +-90 degrees
  (gimbal lock) roll carries the whole turn about the vertical and yaw is 0. Matrices are
  row-major except in Open3D's JSON, which is column-major, as Open3D writes it.
- **Camera frames** are OpenCV optical frames (x right, y down, z forward), which ROS calls an
  ``*_optical_frame`` (REP 103): a ROS camera driver's ``camera_link`` (x forward, z up) is not
  this frame.
- **Cameras left out.** A camera the calibration did not place (ambiguous, contradicted,
  unconnected) has no transform: it is left out of every file, with a comment saying why (in
  JSON, which has no comments, under the ``jaxgng`` key; the ``.log`` names cameras by index).
- **Numbers** are written with the shortest text that reads back as the same double (``repr``),
  with a decimal point, so YAML 1.1 readers (PyYAML, ROS) read floats, not strings.

Every file is written atomically (``jaxgng.io.atomic``); none is written unless all can be.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from jaxgng.io.atomic import _exists, _write_atomically
from jaxgng.io.rgbd import Intrinsics

FORMATS = ("ros2", "urdf", "opencv", "kalibr", "open3d")
FILES = {
    "ros2": ("tf_static.yaml", "tf_static.launch.py"),
    "urdf": ("cameras.urdf",),
    "opencv": ("extrinsics_opencv.yml",),
    "kalibr": ("camchain.yaml",),
    "open3d": ("trajectory.json", "trajectory.log"),
}
WORLD_FRAME = "world"
# tf2 / URDF frame names: letters, digits, "_" and "/" (a namespace), not starting with "/"
_FRAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_/]*")


# --- rotations -------------------------------------------------------------------------------


def rotation_to_quaternion(rotation) -> np.ndarray:
    """The unit quaternion ``(x, y, z, w)`` of a rotation matrix, with ``w >= 0``.

    Shepperd's method: the largest of ``(trace, R00, R11, R22)`` picks the component computed
    from a square root, so a half turn (trace -1, ``w = 0``) is as exact as any other rotation.

    Args:
      rotation: f[3, 3] a rotation matrix (orthonormal, determinant +1).

    Returns:
      f64[4] ``(x, y, z, w)``.
    """
    r = np.asarray(rotation, np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"a rotation is a finite 3x3 matrix; got shape {r.shape}")
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    pick = int(np.argmax([trace, r[0, 0], r[1, 1], r[2, 2]]))
    if pick == 0:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif pick == 1:
        s = 2.0 * math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 0.0))
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif pick == 2:
        s = 2.0 * math.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 0.0))
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 0.0))
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    q = np.asarray(q, np.float64)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rpy_to_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """f64[3, 3] ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``: URDF's fixed-axis roll-pitch-yaw."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def rotation_to_rpy(rotation) -> np.ndarray:
    """Fixed-axis ``(roll, pitch, yaw)`` in radians with ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Pitch is in [-pi/2, pi/2], roll and yaw in (-pi, pi]. Yaw comes from the first column and
    roll from what is left once yaw and pitch are undone, so the angles rebuild the matrix to
    rounding error everywhere, gimbal lock included: at pitch = +-pi/2 (first column +-z) only
    roll -+ yaw is defined, and yaw is set to 0.

    Args:
      rotation: f[3, 3] a rotation matrix.

    Returns:
      f64[3] ``(roll, pitch, yaw)``.
    """
    r = np.asarray(rotation, np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"a rotation is a finite 3x3 matrix; got shape {r.shape}")
    horizontal = math.hypot(r[0, 0], r[1, 0])  # |cos(pitch)|
    pitch = math.atan2(-r[2, 0], horizontal)
    # below this the first column's horizontal part is rounding noise: gimbal lock
    yaw = math.atan2(r[1, 0], r[0, 0]) if horizontal > 1e-12 else 0.0
    rest = rpy_to_rotation(0.0, pitch, yaw).T @ r  # = Rx(roll)
    roll = math.atan2(rest[2, 1], rest[1, 1])
    return np.array([roll, pitch, yaw])


def _rigid(pose, where: str) -> np.ndarray:
    """f64[4, 4] ``pose`` with its rotation projected onto SO(3) (it must be close to one)."""
    pose = np.asarray(pose, np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"{where}: a pose is a finite 4x4 matrix; got shape {pose.shape}")
    rotation = pose[:3, :3]
    if (
        not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-9)
        or np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6
        or np.linalg.det(rotation) <= 0
    ):
        raise ValueError(
            f"{where}: not a rigid transform (rotation and translation, last row 0001)"
        )
    u, _, vt = np.linalg.svd(rotation)
    out = np.eye(4)
    out[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    out[:3, 3] = pose[:3, 3]
    return out


# --- the rig ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CameraRig:
    """Calibrated cameras ready to export: one parent frame, a frame name and pose per camera.

    Attributes:
      parent: the parent frame's name.
      frames: per camera its frame name.
      poses: per camera f64[4, 4] camera -> parent (``X_parent = T @ X_camera``, a proper
        rotation), or None for a camera that is not placed.
      status: per camera ``"reference"``, ``"placed"``, ``"ambiguous"``, ``"contradicted"`` or
        ``"unconnected"`` (``MultiViewResult.cameras``).
      reasons: per camera why it is not placed ("" when it is).
      sources: per camera what it was made from (a file name), for the files' comments.
      intrinsics: per camera an ``Intrinsics`` or None.
      reference: the index of the reference camera.
      world: whether ``parent`` is a gravity-aligned world frame (z up) rather than the
        reference camera's frame.
    """

    parent: str
    frames: tuple
    poses: tuple
    status: tuple
    reasons: tuple
    sources: tuple
    intrinsics: tuple
    reference: int
    world: bool = False

    @property
    def placed(self) -> list[int]:
        """The indices of the cameras with a pose, in order."""
        return [c for c, pose in enumerate(self.poses) if pose is not None]

    @property
    def children(self) -> list[int]:
        """The placed cameras that are not the parent frame itself (those a tf tree links)."""
        return [c for c in self.placed if self.frames[c] != self.parent]


def frame_name(name: str) -> str:
    """A tf2 / URDF frame name made of ``name``: other characters become ``_``; a leading digit
    or an empty name gets ``camera_`` in front (``"camera 0"`` -> ``camera_0``, ``"0"`` ->
    ``camera_0``)."""
    text = re.sub(r"[^A-Za-z0-9_]", "_", str(name)).strip("_")
    return text if text and not text[0].isdigit() else f"camera_{text}"


def check_frame(name, what: str) -> str:
    """``name`` when it is a valid tf2 / URDF frame name, else ValueError naming ``what``."""
    if not isinstance(name, str) or not _FRAME.fullmatch(name) or "//" in name:
        raise ValueError(
            f"{what} must be a frame name of letters, digits, '_' and '/' (not first, not "
            f"doubled); got {name!r}"
        )
    return name


def camera_frames(names, frame_prefix: str = "") -> list[str]:
    """The frame name of each camera: ``frame_prefix`` + ``frame_name(name)``; a name given
    twice gets ``_<index>`` appended to each of its cameras.

    Raises:
      ValueError: a prefix or name that makes no valid frame name.
    """
    if not isinstance(frame_prefix, str) or (frame_prefix and not _FRAME.fullmatch(frame_prefix)):
        raise ValueError(
            f"frame_prefix must be letters, digits, '_' and '/' (not first); got {frame_prefix!r}"
        )
    frames = [frame_prefix + frame_name(name) for name in names]
    repeated = {f for f in frames if frames.count(f) > 1}
    frames = [f"{f}_{c}" if f in repeated else f for c, f in enumerate(frames)]
    for c, frame in enumerate(frames):
        check_frame(frame, f"the frame of camera {c}")
    return frames


def camera_rig(
    result,
    *,
    names=None,
    frames=None,
    sources=None,
    intrinsics=None,
    world=None,
    frame_prefix: str = "",
    reference_frame: str | None = None,
) -> CameraRig:
    """The cameras of a ``MultiViewResult`` as a ``CameraRig`` for the writers.

    Args:
      result: a ``MultiViewResult`` (``poses``, ``reference``, ``cameras``).
      names: per camera a name its frame is made of (``camera_frames``; default
        ``camera_<i>``); repeated names get ``_<index>`` appended.
      frames: instead of ``names``, the frame names themselves, used as given (``frame_prefix``
        is then left out).
      sources: per camera what it came from, for the comments (default: the frames).
      intrinsics: None, one ``Intrinsics`` for every camera, or one (or None) per camera.
      world: None (the parent is the reference camera's frame) or f64[4, 4] reference ->
        world (``X_world = W @ X_reference``), e.g. ``jaxgng.analysis.walkable.floor_frame``.
      frame_prefix: put in front of every camera frame name (``"rig1/"``, ``"cam_"``).
      reference_frame: the parent frame's name (default: the reference camera's frame, or
        ``"world"`` with ``world``). It must not be another camera's frame.

    Returns:
      A ``CameraRig``.
    """
    poses = list(result.poses)
    n = len(poses)
    reference = int(result.reference)
    if frames is not None:
        if names is not None or frame_prefix:
            raise ValueError("give names (and frame_prefix) or frames, not both")
        frames = [check_frame(f, f"frames[{c}]") for c, f in enumerate(frames)]
        if len(set(frames)) != len(frames):
            raise ValueError(f"frames must differ from each other; got {frames}")
    else:
        names = [f"camera_{c}" for c in range(n)] if names is None else list(names)
        if len(names) != n:
            raise ValueError(f"give one name per camera: {len(names)} names for {n} cameras")
        frames = camera_frames(names, frame_prefix)
    if len(frames) != n:
        raise ValueError(f"give one frame per camera: {len(frames)} frames for {n} cameras")
    sources = list(frames) if sources is None else [str(s) for s in sources]
    if len(sources) != n:
        raise ValueError(f"give one source per camera: {len(sources)} for {n} cameras")
    if isinstance(intrinsics, Intrinsics) or intrinsics is None:
        intrinsics = [intrinsics] * n
    intrinsics = list(intrinsics)
    if len(intrinsics) != n or not all(k is None or isinstance(k, Intrinsics) for k in intrinsics):
        raise ValueError(
            f"intrinsics must be None, one jaxgng.io.Intrinsics, or one (or None) per camera ({n})"
        )
    if world is not None:
        world = _rigid(world, "world (reference -> world)")
    parent = reference_frame
    if parent is None:
        parent = WORLD_FRAME if world is not None else frames[reference]
    check_frame(parent, "reference_frame")
    for c, frame in enumerate(frames):
        if frame == parent and (world is not None or c != reference):
            raise ValueError(
                f"reference_frame {parent!r} is camera {c}'s frame; name the parent frame "
                "something else"
            )
    rows = list(getattr(result, "cameras", None) or [])
    status, reasons, moved = [], [], []
    for c, pose in enumerate(poses):
        row = rows[c] if c < len(rows) else {}
        if pose is None:
            status.append(row.get("status") or "unconnected")
            reasons.append(row.get("reason") or "not connected to the reference camera")
            moved.append(None)
            continue
        status.append("reference" if c == reference else (row.get("status") or "placed"))
        reasons.append("")
        pose = _rigid(pose, f"the pose of camera {c}")
        moved.append(pose if world is None else _rigid(world @ pose, f"camera {c} in the world"))
    return CameraRig(
        parent=parent,
        frames=tuple(frames),
        poses=tuple(moved),
        status=tuple(status),
        reasons=tuple(reasons),
        sources=tuple(sources),
        intrinsics=tuple(intrinsics),
        reference=reference,
        world=world is not None,
    )


# --- text helpers ----------------------------------------------------------------------------


def _number(value) -> str:
    """The shortest text of a double that reads back exactly, always with a decimal point."""
    text = repr(float(value) + 0.0)  # + 0.0: no "-0.0"
    mantissa, _, exponent = text.partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    return f"{mantissa}e{exponent}" if exponent else mantissa


def _numbers(values) -> str:
    return ", ".join(_number(v) for v in np.asarray(values, np.float64).reshape(-1))


def _quoted(text: str) -> str:
    """A double-quoted YAML / Python string."""
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _parent_words(rig: CameraRig) -> str:
    if rig.world:
        return (
            f"{rig.parent}: gravity-aligned, z up, origin on the floor under the reference "
            f"camera {rig.frames[rig.reference]}, x along its view direction on the floor"
        )
    return f"{rig.parent}: the reference camera's optical frame"


def _header(rig: CameraRig, title: str, transform: str, rotation: str = "") -> list[str]:
    """The comment lines every file starts with: what it is, the conventions, who is missing."""
    lines = [
        f"jaxgng calibration: {title}",
        f"parent frame {_parent_words(rig)}",
        transform,
        "units: metres" + (f"; {rotation}" if rotation else ""),
        "camera frames: OpenCV optical frames (x right, y down, z forward)",
    ]
    left_out = _left_out(rig)
    if left_out:
        lines.append("not placed, so left out:")
        lines += [f"  {line}" for line in left_out]
    return lines


def _left_out(rig: CameraRig) -> list[str]:
    lines = []
    for c, pose in enumerate(rig.poses):
        if pose is not None:
            continue
        reason = rig.reasons[c]
        if not reason.startswith(rig.status[c]):
            reason = f"{rig.status[c]}: {reason}"
        lines.append(_one_line(f"{rig.frames[c]} ({rig.sources[c]}): {reason}"))
    return lines


def _comment(lines, mark: str = "#") -> str:
    return "".join(f"{mark} {line}".rstrip() + "\n" for line in lines)


def _matrix_text(pose) -> str:
    return "[" + ", ".join("[" + _numbers(row) + "]" for row in pose) + "]"


# --- ROS 2 -----------------------------------------------------------------------------------


def ros2_transforms(rig: CameraRig) -> list[dict]:
    """One ``{parent, child, translation (x, y, z), rotation (x, y, z, w)}`` per linked camera."""
    out = []
    for c in rig.children:
        pose = rig.poses[c]
        out.append(
            {
                "parent": rig.parent,
                "child": rig.frames[c],
                "translation": pose[:3, 3].copy(),
                "rotation": rotation_to_quaternion(pose[:3, :3]),
            }
        )
    return out


def write_ros2(folder, rig: CameraRig, *, overwrite: bool = False) -> list[Path]:
    """``tf_static.yaml`` (the transforms as ``geometry_msgs/TransformStamped`` fields) and
    ``tf_static.launch.py`` (one ``tf2_ros`` ``static_transform_publisher`` per camera).

    The launch file uses the named arguments (``--x ... --qw --frame-id --child-frame-id``) of
    ROS 2 Humble and later: ``ros2 launch tf_static.launch.py``.
    """
    folder = Path(folder)
    transforms = ros2_transforms(rig)
    convention = (
        "each transform: frame_id = parent, child_frame_id = camera, maps camera -> parent "
        "(X_parent = R X_camera + t, t the camera centre in the parent)"
    )
    quaternions = "quaternions (x, y, z, w), unit, w >= 0"
    yaml = _comment(_header(rig, "static transforms for ROS 2 tf2", convention, quaternions))
    yaml += f"parent_frame: {_quoted(rig.parent)}\n"
    yaml += "transforms:" + (" []\n" if not transforms else "\n")
    for row in transforms:
        (x, y, z), (qx, qy, qz, qw) = row["translation"], row["rotation"]
        yaml += (
            "  - header:\n"
            f"      frame_id: {_quoted(row['parent'])}\n"
            f"    child_frame_id: {_quoted(row['child'])}\n"
            "    transform:\n"
            f"      translation: {{x: {_number(x)}, y: {_number(y)}, z: {_number(z)}}}\n"
            f"      rotation: {{x: {_number(qx)}, y: {_number(qy)}, z: {_number(qz)}, "
            f"w: {_number(qw)}}}\n"
        )
    table = "".join(
        f"    ({_quoted(row['parent'])}, {_quoted(row['child'])}, "
        f"{_numbers(row['translation'])}, {_numbers(row['rotation'])}),\n"
        for row in transforms
    )
    launch = (
        '"""ROS 2 launch file: the jaxgng camera calibration as static tf2 transforms.\n\n'
        "Run: ros2 launch tf_static.launch.py   (ROS 2 Humble or later)\n"
        '"""\n\n'
        + _comment(
            _header(rig, "a tf2_ros static_transform_publisher per camera", convention, quaternions)
        )
        + "\nfrom launch import LaunchDescription\nfrom launch_ros.actions import Node\n\n"
        "# (parent frame, child frame, x, y, z in metres, quaternion qx, qy, qz, qw)\n"
        "TRANSFORMS = [\n" + table + "]\n" + _LAUNCH_BODY
    )
    names = FILES["ros2"]
    return [
        _write_text(folder / names[0], yaml, overwrite),
        _write_text(folder / names[1], launch, overwrite),
    ]


_LAUNCH_BODY = """

def generate_launch_description():
    nodes = []
    for parent, child, x, y, z, qx, qy, qz, qw in TRANSFORMS:
        translation = ["--x", repr(x), "--y", repr(y), "--z", repr(z)]
        rotation = ["--qx", repr(qx), "--qy", repr(qy), "--qz", repr(qz), "--qw", repr(qw)]
        frames = ["--frame-id", parent, "--child-frame-id", child]
        nodes.append(
            Node(
                package="tf2_ros",
                executable="static_transform_publisher",
                name="jaxgng_tf_" + child.replace("/", "_"),
                arguments=translation + rotation + frames,
            )
        )
    return LaunchDescription(nodes)
"""


# --- URDF ------------------------------------------------------------------------------------


def write_urdf(path, rig: CameraRig, *, robot: str = "jaxgng_cameras", overwrite=False) -> Path:
    """A URDF: the parent link, one link per placed camera, one fixed joint per camera whose
    ``<origin xyz rpy>`` is the camera's pose in the parent (camera -> parent)."""
    from xml.sax.saxutils import quoteattr

    convention = (
        "each fixed joint: origin = the camera (child link) in the parent link, camera -> parent"
    )
    rpy = "rpy fixed-axis roll, pitch, yaw in radians: R = Rz(yaw) Ry(pitch) Rx(roll)"
    lines = _header(rig, "URDF of the cameras", convention, rpy)
    # "--" may not appear inside an XML comment
    comment = "\n".join(f"  {line}".replace("--", "- -") for line in lines)
    text = f'<?xml version="1.0"?>\n<!--\n{comment}\n-->\n<robot name={quoteattr(robot)}>\n'
    text += f"  <link name={quoteattr(rig.parent)}/>\n"
    for c in rig.children:
        text += f"  <link name={quoteattr(rig.frames[c])}/>\n"
    for c in rig.children:
        pose, child = rig.poses[c], rig.frames[c]
        joint = f"{rig.parent}_to_{child}".replace("/", "_")
        text += (
            f'  <joint name={quoteattr(joint)} type="fixed">\n'
            f"    <parent link={quoteattr(rig.parent)}/>\n"
            f"    <child link={quoteattr(child)}/>\n"
            f'    <origin xyz="{" ".join(_number(v) for v in pose[:3, 3])}" '
            f'rpy="{" ".join(_number(v) for v in rotation_to_rpy(pose[:3, :3]))}"/>\n'
            "  </joint>\n"
        )
    for line in _left_out(rig):
        text += f"  <!-- not placed: {line.replace('--', '- -')} -->\n"
    text += "</robot>\n"
    return _write_text(path, text, overwrite)


# --- OpenCV ----------------------------------------------------------------------------------


def _opencv_matrix(name: str, matrix, indent: str) -> str:
    matrix = np.asarray(matrix, np.float64)
    rows, cols = matrix.shape
    pad = indent + " " * 10
    data = (",\n" + pad).join(_numbers(row) for row in matrix)
    return (
        f"{indent}{name}: !!opencv-matrix\n"
        f"{indent}   rows: {rows}\n{indent}   cols: {cols}\n{indent}   dt: d\n"
        f"{indent}   data: [ {data} ]\n"
    )


def write_opencv(path, rig: CameraRig, *, overwrite: bool = False) -> Path:
    """An OpenCV ``FileStorage`` YAML: per placed camera ``name``, ``R`` (3x3), ``t`` (3x1),
    camera -> parent, and ``K``, ``image_width``, ``image_height`` when known.

    Read it with ``fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)``,
    ``camera = fs.getNode("cameras").at(i)``, ``camera.getNode("R").mat()``. ``cv2.projectPoints``
    wants the inverse (parent -> camera): ``rvec = cv2.Rodrigues(R.T)[0]``, ``tvec = -R.T @ t``.
    """
    convention = "R, t: camera -> parent, X_parent = R X_camera + t; K: the pinhole camera matrix"
    text = "%YAML:1.0\n---\n" + _comment(_header(rig, "OpenCV FileStorage", convention))
    text += f"parent_frame: {_quoted(rig.parent)}\n"
    text += f"convention: {_quoted('X_parent = R * X_camera + t (metres)')}\n"
    text += "cameras:" + (" []\n" if not rig.placed else "\n")
    for c in rig.placed:
        pose, camera = rig.poses[c], rig.intrinsics[c]
        text += f"   -\n      name: {_quoted(rig.frames[c])}\n      index: {c}\n"
        text += _opencv_matrix("R", pose[:3, :3], " " * 6)
        text += _opencv_matrix("t", pose[:3, 3:], " " * 6)
        if camera is not None:
            text += _opencv_matrix("K", camera.matrix, " " * 6)
            if camera.width is not None and camera.height is not None:
                text += f"      image_width: {camera.width}\n      image_height: {camera.height}\n"
    return _write_text(path, text, overwrite)


# --- Kalibr ----------------------------------------------------------------------------------


def write_kalibr(path, rig: CameraRig, *, overwrite: bool = False) -> Path:
    """A Kalibr-style ``camchain.yaml``: ``cam0``, ``cam1``, ... the placed cameras in order;
    ``camN.T_cn_cnm1`` (N >= 1) maps camera N-1 -> camera N (``X_cn = T X_cnm1``), the inverse
    of camera N's pose times camera N-1's; ``intrinsics`` ``[fu, fv, pu, pv]`` and
    ``resolution`` ``[width, height]`` when known (no distortion: the clouds were made without
    it)."""
    convention = (
        "camN.T_cn_cnm1: camera N-1 -> camera N, X_cn = T_cn_cnm1 X_cnm1 (4x4, row by row); "
        "cam0 is placed in the parent frame by tf_static.yaml / extrinsics.json"
    )
    text = _comment(_header(rig, "Kalibr-style camera chain", convention))
    placed = rig.placed
    if not placed:
        text += "{}\n"
    for n, c in enumerate(placed):
        camera = rig.intrinsics[c]
        text += f"cam{n}:\n  # {_one_line(rig.frames[c])} ({_one_line(rig.sources[c])})\n"
        if n > 0:
            chain = np.linalg.inv(rig.poses[c]) @ rig.poses[placed[n - 1]]
            chain[3] = (0.0, 0.0, 0.0, 1.0)
            text += "  T_cn_cnm1:\n" + "".join(f"  - [{_numbers(row)}]\n" for row in chain)
        text += "  camera_model: pinhole\n"
        if camera is None:
            text += "  # intrinsics unknown: the views were clouds (give --rgbd --intrinsics)\n"
            continue
        text += f"  intrinsics: [{_numbers([camera.fx, camera.fy, camera.cx, camera.cy])}]\n"
        text += "  distortion_model: radtan\n  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]\n"
        if camera.width is not None and camera.height is not None:
            text += f"  resolution: [{camera.width}, {camera.height}]\n"
    return _write_text(path, text, overwrite)


# --- Open3D ----------------------------------------------------------------------------------


def write_open3d(folder, rig: CameraRig, *, overwrite: bool = False) -> list[Path]:
    """``trajectory.json`` (Open3D's ``PinholeCameraTrajectory``) and ``trajectory.log``
    (Redwood), the placed cameras in order, so ``open3d.io.read_pinhole_camera_trajectory``
    gives parameters to ``integrate`` a TSDF with directly.

    The JSON's ``extrinsic`` is parent -> camera (``X_camera = E @ X_parent``, the inverse of the
    camera's pose), 16 numbers column-major, its ``intrinsic_matrix`` column-major too (Open3D's
    defaults where unknown: width and height -1, the identity matrix); the ``jaxgng`` key names
    the cameras and the ones left out. Each ``.log`` block is a line ``i i i+1`` (``i`` the
    camera's index, so a missing camera leaves a gap) and the 4x4 camera -> parent matrix, row
    by row.
    """
    import json

    folder = Path(folder)
    parameters, blocks = [], []
    for c in rig.placed:
        pose, camera = rig.poses[c], rig.intrinsics[c]
        extrinsic = np.linalg.inv(pose)
        extrinsic[3] = (0.0, 0.0, 0.0, 1.0)
        matrix = np.eye(3) if camera is None else camera.matrix
        size = (-1, -1)
        if camera is not None and camera.width is not None and camera.height is not None:
            size = (camera.width, camera.height)
        parameters.append(
            {
                "class_name": "PinholeCameraParameters",
                "extrinsic": [float(v) for v in extrinsic.T.reshape(-1)],
                "intrinsic": {
                    "height": int(size[1]),
                    "intrinsic_matrix": [float(v) for v in matrix.T.reshape(-1)],
                    "width": int(size[0]),
                },
                "version_major": 1,
                "version_minor": 0,
            }
        )
        rows = "".join(" ".join(_number(v) for v in row) + "\n" for row in pose)
        blocks.append(f"{c} {c} {c + 1}\n{rows}")
    document = {
        "class_name": "PinholeCameraTrajectory",
        "parameters": parameters,
        "version_major": 1,
        "version_minor": 0,
        "jaxgng": {
            "conventions": _header(
                rig,
                "Open3D PinholeCameraTrajectory",
                "extrinsic: parent -> camera (X_camera = E X_parent), the inverse of the camera's "
                "pose, column-major; trajectory.log: camera -> parent, row-major",
            ),
            "cameras": [rig.frames[c] for c in rig.placed],
            "camera_indices": rig.placed,
            "left_out": _left_out(rig),
        },
    }
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    names = FILES["open3d"]
    return [
        _write_text(folder / names[0], text, overwrite),
        _write_text(folder / names[1], "".join(blocks), overwrite),
    ]


# --- all of them -----------------------------------------------------------------------------


def check_formats(formats) -> tuple[str, ...]:
    """``formats`` as a tuple of names from ``FORMATS`` (``"all"``: every one)."""
    if isinstance(formats, str):
        formats = FORMATS if formats == "all" else (formats,)
    formats = tuple(formats)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"unknown export format(s) {unknown}; choose from {', '.join(FORMATS)}")
    return tuple(f for f in FORMATS if f in formats)


def export_paths(folder, formats=FORMATS) -> list[Path]:
    """The files ``write_exports`` writes into ``folder`` for ``formats``."""
    return [Path(folder) / name for f in check_formats(formats) for name in FILES[f]]


def write_exports(
    result,
    folder,
    *,
    formats=FORMATS,
    names=None,
    frames=None,
    sources=None,
    intrinsics=None,
    world=None,
    frame_prefix: str = "",
    reference_frame: str | None = None,
    overwrite: bool = False,
) -> dict[str, list[Path]]:
    """Write a calibration in the formats robots and pipelines read (see the module docstring).

    Args:
      result: a ``MultiViewResult`` from ``jaxgng.build_map`` (or a ``CameraRig``, written as
        it is; then the naming arguments must be left out).
      folder: an existing folder.
      formats: names from ``FORMATS`` (``"all"``, the default: every one).
      names, frames, sources, intrinsics, world, frame_prefix, reference_frame: as in
        ``camera_rig``.
      overwrite: replace existing files; otherwise none is written when one exists.

    Returns:
      ``{format: [paths written]}``.
    """
    formats = check_formats(formats)
    if isinstance(result, CameraRig):
        given = (names, frames, sources, intrinsics, world, reference_frame)
        if any(value is not None for value in given) or frame_prefix:
            raise ValueError("a CameraRig is written as it is: leave the naming arguments out")
        rig = result
    else:
        rig = camera_rig(
            result,
            names=names,
            frames=frames,
            sources=sources,
            intrinsics=intrinsics,
            world=world,
            frame_prefix=frame_prefix,
            reference_frame=reference_frame,
        )
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"the folder {folder} does not exist; create it first")
    if not overwrite:
        for path in export_paths(folder, formats):
            if path.exists():
                raise _exists(path)
    written = {}
    for name in formats:
        if name == "ros2":
            written[name] = write_ros2(folder, rig, overwrite=overwrite)
        elif name == "urdf":
            written[name] = [write_urdf(folder / FILES[name][0], rig, overwrite=overwrite)]
        elif name == "opencv":
            written[name] = [write_opencv(folder / FILES[name][0], rig, overwrite=overwrite)]
        elif name == "kalibr":
            written[name] = [write_kalibr(folder / FILES[name][0], rig, overwrite=overwrite)]
        else:
            written[name] = write_open3d(folder, rig, overwrite=overwrite)
    return written


def _write_text(path, text: str, overwrite: bool) -> Path:
    return _write_atomically(
        Path(path), lambda temporary: temporary.write_text(text, encoding="utf-8"), overwrite
    )
