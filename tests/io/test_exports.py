"""jaxgng.io.exports: every format read back by its own tool's reader gives the same matrices."""

import math
import sys
import types
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxgng.io import Intrinsics
from jaxgng.io.exports import (
    FILES,
    FORMATS,
    camera_frames,
    camera_rig,
    export_paths,
    frame_name,
    rotation_to_quaternion,
    rotation_to_rpy,
    rpy_to_rotation,
    write_exports,
)
from tests.helpers import fake_result

yaml = pytest.importorskip("yaml")

TOLERANCE = 1e-9
HALF = math.sqrt(0.5)


def axis_turn(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return Rotation.from_rotvec(axis * angle).as_matrix()


def pose(rotation, translation):
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, translation
    return out


REASON = "ambiguous: two poses 180 deg / 40 cm apart -- score within 3 %"
POSES = [
    np.eye(4),  # 0: the reference
    pose(rpy_to_rotation(0.3, -0.4, 1.2), (1.0, -0.2, 0.5)),  # 1: a general pose
    pose(np.diag([1.0, -1.0, -1.0]), (0.0, 0.1, 3.0)),  # 2: half a turn about x (trace -1)
    None,  # 3: not placed
    pose(rpy_to_rotation(0.7, math.pi / 2, -0.4), (-1.0, 2.0, 0.1)),  # 4: pitch +90 (gimbal)
    pose(axis_turn((1, 1, 0), math.pi), (0.2, 0.3, -0.4)),  # 5: half a turn off the axes
    pose(rpy_to_rotation(0.2, -math.pi / 2, 0.9), (0.5, 0.5, 0.5)),  # 6: pitch -90 (gimbal)
]
STATUS = ["reference", "placed", "placed", "ambiguous", "placed", "placed", "placed"]
NAMES = ["front", "left", "back", "door", "ceiling", "corner", "floor cam"]
FRAMES = ["front", "left", "back", "door", "ceiling", "corner", "floor_cam"]
CAMERA = Intrinsics(525.0, 526.0, 319.5, 239.5, 640, 480)


@pytest.fixture
def result():
    cameras = [{"status": s, "reason": REASON if s == "ambiguous" else ""} for s in STATUS]
    return fake_result(POSES, cameras)


def matrix_of(translation, quaternion_xyzw):
    return pose(Rotation.from_quat(quaternion_xyzw).as_matrix(), translation)


# --- rotations -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "rotation, want",
    [
        (np.eye(3), (0, 0, 0, 1)),
        (np.diag([1.0, -1.0, -1.0]), (1, 0, 0, 0)),  # half turns: trace -1, w = 0
        (np.diag([-1.0, 1.0, -1.0]), (0, 1, 0, 0)),
        (np.diag([-1.0, -1.0, 1.0]), (0, 0, 1, 0)),
        (axis_turn((1, 1, 0), math.pi), (HALF, HALF, 0, 0)),
        (axis_turn((1, 1, 1), math.pi), (3**-0.5, 3**-0.5, 3**-0.5, 0)),
        (axis_turn((0, 0, 1), math.pi / 2), (0, 0, HALF, HALF)),
        (axis_turn((0, 0, 1), -math.pi / 2), (0, 0, -HALF, HALF)),  # w >= 0 kept
    ],
)
def test_quaternion_known_answers(rotation, want):
    got = rotation_to_quaternion(rotation)
    want = np.asarray(want, float)
    assert got[3] >= 0
    if want[3] == 0:  # a half turn: q and -q are the same rotation, both with w = 0
        assert np.allclose(got, want, atol=1e-12) or np.allclose(got, -want, atol=1e-12)
    else:
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_quaternion_rebuilds_every_rotation_half_turns_included():
    rng = np.random.default_rng(0)
    rotations = list(Rotation.random(300, random_state=1).as_matrix())
    for gap in (0.0, 1e-12, 1e-9, 1e-6, 1e-3):  # angles up to pi, about random axes
        for _ in range(20):
            rotations.append(axis_turn(rng.normal(size=3), math.pi - gap))
    for rotation in rotations:
        q = rotation_to_quaternion(rotation)
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), rotation, atol=1e-12)


def test_rpy_known_answers_and_gimbal_lock():
    np.testing.assert_allclose(rotation_to_rpy(rpy_to_rotation(0.1, 0.2, 0.3)), [0.1, 0.2, 0.3])
    # URDF's convention is scipy's extrinsic "xyz": R = Rz(yaw) Ry(pitch) Rx(roll)
    np.testing.assert_allclose(
        rpy_to_rotation(0.1, 0.2, 0.3), Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_matrix()
    )
    # pitch +90: only roll - yaw is defined; yaw is 0 and roll takes it all
    roll, pitch, yaw = rotation_to_rpy(rpy_to_rotation(0.7, math.pi / 2, -0.4))
    assert pitch == pytest.approx(math.pi / 2, abs=1e-12) and yaw == 0.0
    assert roll == pytest.approx(1.1, abs=1e-12)
    # pitch -90: roll + yaw
    roll, pitch, yaw = rotation_to_rpy(rpy_to_rotation(0.2, -math.pi / 2, 0.9))
    assert pitch == pytest.approx(-math.pi / 2, abs=1e-12) and yaw == 0.0
    assert roll == pytest.approx(1.1, abs=1e-12)
    # half turns: some valid angles, the same matrix
    for rotation in (
        np.diag([1.0, -1.0, -1.0]),
        np.diag([-1.0, 1.0, -1.0]),
        np.diag([-1.0] * 2 + [1.0]),
    ):
        rebuilt = Rotation.from_euler("xyz", rotation_to_rpy(rotation)).as_matrix()
        np.testing.assert_allclose(rebuilt, rotation, atol=1e-12)


@pytest.mark.parametrize("gap", [0.0, 1e-14, 1e-11, 1e-8, 1e-5, 1e-2])
@pytest.mark.parametrize("sign", [1, -1])
def test_rpy_rebuilds_the_matrix_near_gimbal_lock(gap, sign):
    rng = np.random.default_rng(int(gap * 1e3) + sign + 1)
    for roll, yaw in rng.uniform(-math.pi, math.pi, (20, 2)):
        rotation = Rotation.from_euler("xyz", [roll, sign * (math.pi / 2 - gap), yaw]).as_matrix()
        rpy = rotation_to_rpy(rotation)
        assert abs(rpy[1]) <= math.pi / 2 + 1e-15
        np.testing.assert_allclose(
            Rotation.from_euler("xyz", rpy).as_matrix(), rotation, atol=TOLERANCE
        )


def test_rpy_rebuilds_random_rotations():
    for rotation in Rotation.random(300, random_state=2).as_matrix():
        rpy = rotation_to_rpy(rotation)
        np.testing.assert_allclose(rpy_to_rotation(*rpy), rotation, atol=1e-12)


# --- the files, read back --------------------------------------------------------------------


def placed_children():
    return [c for c, p in enumerate(POSES) if p is not None and c != 0]


def test_ros2_yaml_and_launch_file_give_the_poses(result, tmp_path):
    written = write_exports(result, tmp_path, formats=["ros2"], names=NAMES)
    assert [p.name for p in written["ros2"]] == list(FILES["ros2"])
    text = (tmp_path / "tf_static.yaml").read_text()
    assert "door (door): " + REASON in text  # the camera left out, and why
    document = yaml.safe_load(text)
    assert document["parent_frame"] == "front"
    rows = document["transforms"]
    assert [row["child_frame_id"] for row in rows] == [FRAMES[c] for c in placed_children()]
    for row, c in zip(rows, placed_children()):
        assert row["header"]["frame_id"] == "front"
        t, q = row["transform"]["translation"], row["transform"]["rotation"]
        assert all(isinstance(v, float) for v in (*t.values(), *q.values()))
        got = matrix_of([t["x"], t["y"], t["z"]], [q["x"], q["y"], q["z"], q["w"]])
        np.testing.assert_allclose(got, POSES[c], atol=TOLERANCE)
        assert q["w"] >= 0

    # the launch file, run with stand-ins for ROS's launch modules
    nodes = []
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda entities: list(entities)
    actions = types.ModuleType("launch_ros.actions")
    actions.Node = lambda **kwargs: nodes.append(kwargs) or kwargs
    launch_ros = types.ModuleType("launch_ros")
    launch_ros.actions = actions
    saved = {name: sys.modules.get(name) for name in ("launch", "launch_ros", "launch_ros.actions")}
    sys.modules.update({"launch": launch, "launch_ros": launch_ros, "launch_ros.actions": actions})
    try:
        namespace = {}
        source = (tmp_path / "tf_static.launch.py").read_text()
        exec(compile(source, "tf_static.launch.py", "exec"), namespace)
        description = namespace["generate_launch_description"]()
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
    assert len(description) == len(nodes) == len(placed_children())
    for node, c in zip(nodes, placed_children()):
        assert node["package"] == "tf2_ros" and node["executable"] == "static_transform_publisher"
        args = node["arguments"]
        value = {args[i]: args[i + 1] for i in range(0, len(args), 2)}
        assert all(isinstance(a, str) for a in args)  # ROS wants strings
        assert value["--frame-id"] == "front" and value["--child-frame-id"] == FRAMES[c]
        got = matrix_of(
            [float(value[k]) for k in ("--x", "--y", "--z")],
            [float(value[k]) for k in ("--qx", "--qy", "--qz", "--qw")],
        )
        np.testing.assert_allclose(got, POSES[c], atol=TOLERANCE)


def test_urdf_joints_give_the_poses(result, tmp_path):
    write_exports(result, tmp_path, formats="urdf", names=NAMES)
    tree = ET.parse(tmp_path / "cameras.urdf")  # a comment holding "--" would not parse
    robot = tree.getroot()
    assert robot.tag == "robot"
    links = [link.get("name") for link in robot.findall("link")]
    assert links == ["front"] + [FRAMES[c] for c in placed_children()]
    joints = robot.findall("joint")
    assert len(joints) == len(placed_children())
    for joint, c in zip(joints, placed_children()):
        assert joint.get("type") == "fixed"
        assert joint.find("parent").get("link") == "front"
        assert joint.find("child").get("link") == FRAMES[c]
        origin = joint.find("origin")
        xyz = [float(v) for v in origin.get("xyz").split()]
        rpy = [float(v) for v in origin.get("rpy").split()]
        got = pose(Rotation.from_euler("xyz", rpy).as_matrix(), xyz)
        np.testing.assert_allclose(got, POSES[c], atol=TOLERANCE)
    assert "door" not in links and "ambiguous" in (tmp_path / "cameras.urdf").read_text()


def read_opencv_yaml(path):
    """OpenCV's FileStorage YAML with PyYAML: its %YAML:1.0 line and !!opencv-matrix tags."""
    text = path.read_text()
    assert text.startswith("%YAML:1.0\n---\n")

    class Loader(yaml.SafeLoader):
        pass

    def matrix(loader, node):
        fields = loader.construct_mapping(node, deep=True)
        assert fields["dt"] == "d"
        return np.array(fields["data"], float).reshape(fields["rows"], fields["cols"])

    Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", matrix)
    return yaml.load(text.split("\n", 1)[1], Loader=Loader)


def test_opencv_yaml_gives_the_poses_and_the_intrinsics(result, tmp_path):
    write_exports(result, tmp_path, formats="opencv", names=NAMES, intrinsics=CAMERA)
    document = read_opencv_yaml(tmp_path / "extrinsics_opencv.yml")
    assert document["parent_frame"] == "front"
    placed = [c for c, p in enumerate(POSES) if p is not None]
    assert [camera["index"] for camera in document["cameras"]] == placed
    for camera, c in zip(document["cameras"], placed):
        assert camera["name"] == FRAMES[c]
        got = pose(camera["R"], camera["t"][:, 0])
        np.testing.assert_allclose(got, POSES[c], atol=TOLERANCE)
        np.testing.assert_array_equal(camera["K"], CAMERA.matrix)
        assert (camera["image_width"], camera["image_height"]) == (640, 480)


def test_opencv_filestorage_reads_it(result, tmp_path):
    cv2 = pytest.importorskip("cv2")
    write_exports(result, tmp_path, formats="opencv", names=NAMES, intrinsics=CAMERA)
    storage = cv2.FileStorage(str(tmp_path / "extrinsics_opencv.yml"), cv2.FILE_STORAGE_READ)
    assert storage.isOpened()
    assert storage.getNode("parent_frame").string() == "front"
    cameras = storage.getNode("cameras")
    placed = [c for c, p in enumerate(POSES) if p is not None]
    assert cameras.size() == len(placed)
    for i, c in enumerate(placed):
        camera = cameras.at(i)
        assert camera.getNode("name").string() == FRAMES[c]
        assert int(camera.getNode("index").real()) == c
        got = pose(camera.getNode("R").mat(), camera.getNode("t").mat()[:, 0])
        np.testing.assert_allclose(got, POSES[c], atol=TOLERANCE)
        np.testing.assert_array_equal(camera.getNode("K").mat(), CAMERA.matrix)
        assert int(camera.getNode("image_width").real()) == 640
    storage.release()


def test_kalibr_chain_gives_the_relative_poses(result, tmp_path):
    write_exports(result, tmp_path, formats="kalibr", names=NAMES, intrinsics=CAMERA)
    chain = yaml.safe_load((tmp_path / "camchain.yaml").read_text())
    placed = [c for c, p in enumerate(POSES) if p is not None]
    assert list(chain) == [f"cam{n}" for n in range(len(placed))]
    assert "T_cn_cnm1" not in chain["cam0"]
    for n, c in enumerate(placed):
        camera = chain[f"cam{n}"]
        assert camera["camera_model"] == "pinhole"
        assert camera["intrinsics"] == [525.0, 526.0, 319.5, 239.5]
        assert camera["resolution"] == [640, 480]
        assert camera["distortion_coeffs"] == [0.0, 0.0, 0.0, 0.0]
        if n:
            # X_cn = T_cn_cnm1 X_cnm1: camera n-1 -> camera n
            want = np.linalg.inv(POSES[c]) @ POSES[placed[n - 1]]
            np.testing.assert_allclose(np.array(camera["T_cn_cnm1"]), want, atol=TOLERANCE)
    text = (tmp_path / "camchain.yaml").read_text()
    assert "door" in text and "ambiguous" in text
    # without intrinsics: no intrinsics nor resolution, a comment instead
    write_exports(result, tmp_path, formats="kalibr", names=NAMES, overwrite=True)
    chain = yaml.safe_load((tmp_path / "camchain.yaml").read_text())
    assert "intrinsics" not in chain["cam1"] and "resolution" not in chain["cam1"]


def test_open3d_reads_the_trajectory_json_and_log(result, tmp_path):
    from jaxgng._util.open3d import open3d

    o3d = open3d()
    write_exports(result, tmp_path, formats="open3d", names=NAMES, intrinsics=CAMERA)
    placed = [c for c, p in enumerate(POSES) if p is not None]
    for name in FILES["open3d"]:
        trajectory = o3d.io.read_pinhole_camera_trajectory(str(tmp_path / name))
        assert len(trajectory.parameters) == len(placed)
        for parameters, c in zip(trajectory.parameters, placed):
            # Open3D's extrinsic is world -> camera: the inverse of the camera's pose
            np.testing.assert_allclose(
                np.asarray(parameters.extrinsic), np.linalg.inv(POSES[c]), atol=TOLERANCE
            )
            if name.endswith(".json"):
                intrinsic = parameters.intrinsic
                assert (intrinsic.width, intrinsic.height) == (640, 480)
                np.testing.assert_allclose(intrinsic.intrinsic_matrix, CAMERA.matrix)
    # the .log: "i i i+1" with the camera's own index, camera -> parent matrices
    lines = (tmp_path / "trajectory.log").read_text().splitlines()
    assert [lines[5 * k] for k in range(len(placed))] == [f"{c} {c} {c + 1}" for c in placed]
    block = np.array([[float(v) for v in line.split()] for line in lines[6:10]])
    np.testing.assert_allclose(block, POSES[1], atol=TOLERANCE)
    import json

    notes = json.loads((tmp_path / "trajectory.json").read_text())["jaxgng"]
    assert notes["cameras"] == [FRAMES[c] for c in placed]
    assert notes["camera_indices"] == placed and "ambiguous" in notes["left_out"][0]


def test_open3d_tsdf_integrates_the_calibrated_cameras(tmp_path):
    from scipy.spatial import cKDTree

    from jaxgng._util.open3d import open3d
    from jaxgng.scenes.synthetic import demo_scene

    o3d = open3d()
    scene = demo_scene(n_cameras=2, seed=0)
    truth = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    result = fake_result(truth, [{"status": "reference"}, {"status": "placed"}])
    write_exports(result, tmp_path, formats="open3d", intrinsics=scene["intrinsics"])
    trajectory = o3d.io.read_pinhole_camera_trajectory(str(tmp_path / "trajectory.json"))
    volume = o3d.pipelines.integration.UniformTSDFVolume(  # a 6.4 m cube of 4 cm voxels
        length=6.4,
        resolution=160,
        sdf_trunc=0.12,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8,
        origin=[-3.2, -3.2, -0.5],
    )
    for (color, depth), camera in zip(scene["images"], trajectory.parameters):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray((color * 255).astype(np.uint8))),
            o3d.geometry.Image(np.ascontiguousarray(depth)),
            depth_scale=1000.0,
            depth_trunc=8.0,
            convert_rgb_to_intensity=False,
        )
        volume.integrate(rgbd, camera.intrinsic, camera.extrinsic)
    fused = np.asarray(volume.extract_point_cloud().points)
    assert len(fused) > 5000
    views = np.concatenate(
        [cloud[:, :3] @ p[:3, :3].T + p[:3, 3] for cloud, p in zip(scene["clouds"], truth)]
    )
    distance, _ = cKDTree(views).query(fused)
    assert np.median(distance) < 0.02, np.median(distance)
    surface = cKDTree(fused)  # and each camera's view is in the volume where it belongs
    for cloud, p in zip(scene["clouds"], truth):
        distance, _ = surface.query(cloud[::20, :3] @ p[:3, :3].T + p[:3, 3])
        # (the inverse convention puts a tenth of camera 1's view 0.6 m off)
        assert np.percentile(distance, 90) < 0.05, np.percentile(distance, 90)


# --- frames, world, reference frame names ----------------------------------------------------


def test_a_world_frame_is_the_parent_of_every_camera(result, tmp_path):
    world = pose(rpy_to_rotation(-math.pi / 2, 0.0, -math.pi / 2), (0.0, 0.0, 1.4))
    write_exports(result, tmp_path, formats=["ros2", "urdf"], names=NAMES, world=world)
    document = yaml.safe_load((tmp_path / "tf_static.yaml").read_text())
    assert document["parent_frame"] == "world"
    placed = [c for c, p in enumerate(POSES) if p is not None]
    assert [row["child_frame_id"] for row in document["transforms"]] == [FRAMES[c] for c in placed]
    for row, c in zip(document["transforms"], placed):
        t, q = row["transform"]["translation"], row["transform"]["rotation"]
        got = matrix_of([t["x"], t["y"], t["z"]], [q["x"], q["y"], q["z"], q["w"]])
        np.testing.assert_allclose(got, world @ POSES[c], atol=TOLERANCE)
    assert "gravity-aligned, z up" in (tmp_path / "tf_static.yaml").read_text()
    links = [
        link.get("name") for link in ET.parse(tmp_path / "cameras.urdf").getroot().iter("link")
    ]
    assert links[0] == "world" and "front" in links


def test_frame_names_prefix_and_reference_frame(result, tmp_path):
    assert frame_name("camera 0") == "camera_0" and frame_name("0") == "camera_0"
    assert frame_name("view-1.ply") == "view_1_ply" and frame_name("") == "camera_"
    assert camera_frames(["a", "a", "b"], "rig/") == ["rig/a_0", "rig/a_1", "rig/b"]
    rig = camera_rig(result, names=NAMES, frame_prefix="rig1/", reference_frame="rig1/base")
    assert rig.parent == "rig1/base" and rig.frames[0] == "rig1/front"
    assert rig.children == [0, 1, 2, 4, 5, 6]  # the reference camera hangs off the base
    write_exports(rig, tmp_path, formats="ros2")
    rows = yaml.safe_load((tmp_path / "tf_static.yaml").read_text())["transforms"]
    assert rows[0]["child_frame_id"] == "rig1/front"
    assert rows[0]["transform"]["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    # frames given as they are (a "/" kept), not made of names
    given = camera_rig(result, frames=[f"r/{f}" for f in FRAMES])
    assert given.frames == tuple(f"r/{f}" for f in FRAMES) and given.parent == "r/front"
    with pytest.raises(ValueError, match="not both"):
        camera_rig(result, frames=FRAMES, names=NAMES)
    with pytest.raises(ValueError, match="differ"):
        camera_rig(result, frames=["a"] * len(FRAMES))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"formats": ["ros"]}, "choose from"),
        ({"reference_frame": "left"}, "is camera 1's frame"),
        ({"reference_frame": "/base"}, "frame name"),
        ({"frame_prefix": "a b"}, "frame_prefix"),
        ({"names": ["a", "b"]}, "one name per camera"),
        ({"intrinsics": [CAMERA]}, "intrinsics must be"),
        ({"world": np.ones((4, 4))}, "not a rigid transform"),
    ],
)
def test_mistakes_are_named(result, tmp_path, kwargs, message):
    kwargs.setdefault("names", NAMES)
    with pytest.raises(ValueError, match=message):
        write_exports(result, tmp_path, **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_a_pose_that_is_not_rigid_is_refused(tmp_path):
    bent = np.eye(4)
    bent[0, 1] = 0.1
    with pytest.raises(ValueError, match="camera 1: not a rigid transform"):
        write_exports(fake_result([np.eye(4), bent], []), tmp_path)
    with pytest.raises(FileNotFoundError, match="create it first"):
        write_exports(fake_result([np.eye(4)], []), tmp_path / "missing")


def test_exports_refuse_to_overwrite_and_leave_no_temporaries(result, tmp_path):
    written = write_exports(result, tmp_path, names=NAMES)
    assert list(written) == list(FORMATS)
    paths = export_paths(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)
    before = {p.name: p.read_bytes() for p in paths}
    (tmp_path / "camchain.yaml").unlink()  # one missing: still none is written
    with pytest.raises(FileExistsError, match="tf_static.yaml exists"):
        write_exports(result, tmp_path, names=NAMES)
    assert not (tmp_path / "camchain.yaml").exists()
    write_exports(result, tmp_path, names=NAMES, overwrite=True)
    assert {p.name: p.read_bytes() for p in paths} == before  # the same bytes: deterministic
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_only_the_reference_placed_writes_empty_but_valid_files(tmp_path):
    from jaxgng._util.open3d import open3d

    result = fake_result([np.eye(4), None], [{"status": "reference"}, {"status": "unconnected"}])
    write_exports(result, tmp_path)
    assert yaml.safe_load((tmp_path / "tf_static.yaml").read_text())["transforms"] == []
    assert ET.parse(tmp_path / "cameras.urdf").getroot().findall("joint") == []
    assert list(yaml.safe_load((tmp_path / "camchain.yaml").read_text())) == ["cam0"]
    trajectory = open3d().io.read_pinhole_camera_trajectory(str(tmp_path / "trajectory.json"))
    assert len(trajectory.parameters) == 1
    assert (
        "camera_1 (camera_1): unconnected: not connected"
        in (tmp_path / "tf_static.launch.py").read_text()
    )
