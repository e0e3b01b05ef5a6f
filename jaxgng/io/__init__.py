"""Files in and out: clouds, RGB-D frames, intrinsics, poses, saved maps, graph exports.

One module per kind of file: ``clouds`` (PLY, PCD, XYZ, PTS), ``rgbd`` (intrinsics, depth and
colour images), ``poses`` (pose files, gravity, ground-truth logs), ``maps`` (saved maps, JSON,
graph exports), ``exports`` (a calibration for ROS 2, URDF, OpenCV, Kalibr and Open3D) and
``atomic`` (how every writer writes). Conventions follow the shared data's
README: camera frames are OpenCV (x right, y down, z forward, metres); pose files hold
camera-to-world matrices (``X_world = P @ X_cam``); ``*_gt.log`` blocks map the first frame
(source) into the second (target).

Every writer is atomic (``jaxgng.io.atomic``): an interrupted write never leaves a broken or
half-written file, and an existing file is replaced only when asked (``overwrite=True``).
Importing this package does not load Open3D; reading or writing a cloud does.
"""

from jaxgng.io.clouds import CLOUD_SUFFIXES, read_cloud, write_cloud
from jaxgng.io.exports import CameraRig, camera_rig, write_exports
from jaxgng.io.maps import (
    MAP_FORMAT,
    MAP_VERSION,
    export_graph_ply,
    graph_to_lineset,
    load_map,
    save_map,
    write_json,
)
from jaxgng.io.poses import (
    quaternion_to_rotation,
    read_gravity,
    read_gt_log,
    read_pose,
    read_slambook_poses,
)
from jaxgng.io.rgbd import (
    IMAGE_SUFFIXES,
    SLAMBOOK_INTRINSICS,
    Intrinsics,
    read_color,
    read_depth,
    read_rgbd_frame,
    rgbd_to_cloud,
)

__all__ = [
    "CLOUD_SUFFIXES",
    "CameraRig",
    "IMAGE_SUFFIXES",
    "MAP_FORMAT",
    "MAP_VERSION",
    "SLAMBOOK_INTRINSICS",
    "Intrinsics",
    "camera_rig",
    "export_graph_ply",
    "graph_to_lineset",
    "load_map",
    "quaternion_to_rotation",
    "read_color",
    "read_cloud",
    "read_depth",
    "read_gravity",
    "read_gt_log",
    "read_pose",
    "read_rgbd_frame",
    "read_slambook_poses",
    "rgbd_to_cloud",
    "save_map",
    "write_cloud",
    "write_exports",
    "write_json",
]
