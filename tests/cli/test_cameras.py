"""jaxgng.cli.cameras: ``jaxgng demo`` and ``jaxgng calibrate`` end to end: the cameras
recovered, the exports and the world frame, units and depth scales, whole runs under --force
and failures."""

import json

import numpy as np
import pytest

from jaxgng import registration as reg
from jaxgng.io import write_cloud
from jaxgng.scenes.synthetic import room_cloud
from tests.helpers import files, pose_errors, rigid, run, truth_result


def rotation_error_deg(pose, truth):
    delta = np.linalg.inv(truth) @ pose
    u, _, vt = np.linalg.svd(delta[:3, :3])
    return np.degrees(np.arccos(np.clip((np.trace(u @ vt) - 1) / 2, -1, 1)))


DEMO_FILES = {
    "extrinsics.json",
    "merged_cloud.ply",
    "merged_cloud.png",
    "merged_map.npz",
    "merged_map.ply",
    "merged_map.png",
    "walkable.png",
    "calibration.png",
    "tf_static.yaml",
    "tf_static.launch.py",
    "cameras.urdf",
    "extrinsics_opencv.yml",
    "camchain.yaml",
    "trajectory.json",
    "trajectory.log",
}


# the whole 4-camera demo (140-150 s, the suite's longest): in `python -m pytest -q -n 2 -m slow`
@pytest.mark.slow
def test_demo_writes_everything_and_refuses_to_overwrite(tmp_path, capsys, scene):
    out = tmp_path / "demo"
    code, stdout, _ = run(capsys, "demo", "-o", out, "--json")
    assert code == 0
    summary = json.loads(stdout)  # --json: stdout is one JSON object
    assert summary["connected"] == [True] * 4
    for row in summary["pose_errors"]:
        assert row["rotation_deg"] < 2.0 and row["translation_m"] < 0.03, row
    names = {p.name for p in out.iterdir()}
    assert names == DEMO_FILES
    extrinsics = json.loads((out / "extrinsics.json").read_text())
    truth = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    for camera, want in zip(extrinsics["cameras"], truth):
        pose = np.array(camera["camera_to_reference"])
        assert rotation_error_deg(pose, want) < 2.0
        assert np.linalg.norm(pose[:3, 3] - want[:3, 3]) < 0.03
    assert 0 < extrinsics["walkable_area_m2"] < scene["free_floor_area"]
    from jaxgng.io import load_map

    nodes = np.asarray(load_map(out / "merged_map.npz").weights)
    assert len(nodes) == summary["merged_nodes"]

    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    code, _, err = run(capsys, "demo", "-o", out)
    assert code == 1 and "exists; pass --force" in err
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


@pytest.mark.xdist_group("demo_scene_4")  # tests/calibration/test_build.py fits the same clouds
def test_calibrate_clouds_recovers_the_cameras(tmp_path, capsys, scene):
    from jaxgng.io import write_cloud

    views = []
    for c, cloud in enumerate(scene["clouds"]):
        views.append(write_cloud(tmp_path / f"view{c}.ply", cloud))
    out = tmp_path / "calib"
    code, stdout, _ = run(
        capsys,
        "calibrate",
        *views,
        "-o",
        out,
        "--no-png",
        "--json",
        "--reference",
        1,
        "--workers",
        1,
    )
    assert code == 0
    summary = json.loads(stdout)
    assert summary["reference"] == 1 and summary["registration"]["workers"] == 1
    extrinsics = json.loads((out / "extrinsics.json").read_text())
    assert extrinsics["reference"] == str(views[1]) and extrinsics["reference_index"] == 1
    truth = [np.linalg.inv(scene["poses"][1]) @ p for p in scene["poses"]]  # in view 1's frame
    for pose, want in zip(summary["poses"], truth):
        assert rotation_error_deg(np.array(pose), want) < 2.0
        assert np.linalg.norm(np.array(pose)[:3, 3] - want[:3, 3]) < 0.03
    assert (out / "extrinsics.json").is_file() and not (out / "merged_map.png").exists()


# --- exports, the world frame, units: build_map replaced by the scene's true poses ------------


def test_demo_writes_the_exports_and_the_picture_in_a_floor_frame(
    tmp_path, capsys, monkeypatch, scene
):
    import yaml

    import jaxgng.calibration.build
    import jaxgng.scenes.synthetic

    truth = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    monkeypatch.setattr(jaxgng.scenes.synthetic, "demo_scene", lambda **kwargs: scene)
    monkeypatch.setattr(
        jaxgng.calibration.build, "build_map", lambda clouds, **kwargs: truth_result(clouds, truth)
    )
    out = tmp_path / "demo"
    code, stdout, stderr = run(
        capsys, "demo", "-o", out, "--world", "floor", "--frame-prefix", "rig1/", "--json"
    )
    assert code == 0, stderr
    assert {p.name for p in out.iterdir()} == DEMO_FILES
    assert set(json.loads(stdout)["outputs"]) == {str(out / name) for name in DEMO_FILES}
    transforms = yaml.safe_load((out / "tf_static.yaml").read_text())["transforms"]
    assert [row["header"]["frame_id"] for row in transforms] == ["world"] * 4
    assert [row["child_frame_id"] for row in transforms] == [f"rig1/camera_{c}" for c in range(4)]
    extrinsics = json.loads((out / "extrinsics.json").read_text())
    assert extrinsics["exports"]["parent_frame"] == "world"
    assert [camera["frame"] for camera in extrinsics["cameras"]] == [
        f"rig1/camera_{c}" for c in range(4)
    ]
    # the world frame: the true floor (z = 0) at z = 0 within 1 cm, z up within 1 degree
    world = np.array(extrinsics["world"]["reference_to_world"]) @ np.linalg.inv(scene["poses"][0])
    floor = np.array([[x, y, 0.0, 1.0] for x in (0.5, 2.5, 4.5) for y in (0.3, 3.7)])
    assert np.abs((world @ floor.T)[2]).max() < 0.01
    assert np.degrees(np.arccos(np.clip(world[2, 2], -1, 1))) < 1.0
    # the camera's pose in the world, as the ROS file has it, is that world frame's
    from scipy.spatial.transform import Rotation

    t, q = transforms[1]["transform"]["translation"], transforms[1]["transform"]["rotation"]
    got = np.eye(4)
    got[:3, :3] = Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix()
    got[:3, 3] = t["x"], t["y"], t["z"]
    np.testing.assert_allclose(got, world @ scene["poses"][1], atol=1e-6)
    # the intrinsics of the virtual cameras went into the OpenCV file
    assert "image_width: 320" in (out / "extrinsics_opencv.yml").read_text()

    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    code, _, err = run(capsys, "demo", "-o", out, "--export", "urdf")
    assert code == 1 and "exists; pass --force" in err
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before


def test_calibrate_refuses_a_cloud_in_millimetres_before_any_fit(tmp_path, capsys, monkeypatch):
    import jaxgng.calibration.build
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    def no_fit(*args, **kwargs):
        raise AssertionError("fitted before refusing")

    monkeypatch.setattr(jaxgng.calibration.build, "build_map", no_fit)
    room = room_cloud(4000, seed=2)
    millimetres = room.copy()
    millimetres[:, :3] *= 1000
    views = [write_cloud(tmp_path / f"mm{c}.ply", millimetres) for c in range(2)]
    out = tmp_path / "out"
    code, _, stderr = run(capsys, "calibrate", *views, "-o", out)
    assert code == 1 and "looks like millimetres" in stderr and "--units mm" in stderr, stderr
    assert not out.exists()

    seen = []

    def fake_build_map(clouds, **kwargs):
        seen.extend(clouds)
        return truth_result(clouds, [np.eye(4), np.eye(4)])

    monkeypatch.setattr(jaxgng.calibration.build, "build_map", fake_build_map)
    code, _, stderr = run(
        capsys, "calibrate", *views, "-o", out, "--units", "mm", "--no-png", "--export", "ros2"
    )
    assert code == 0, stderr
    np.testing.assert_allclose(seen[0][:, :3], room[:, :3], rtol=1e-5, atol=1e-6)  # metres
    assert (out / "tf_static.yaml").is_file() and not (out / "cameras.urdf").exists()
    # --units m takes them as they are; converting metres again is refused
    monkeypatch.setattr(jaxgng.calibration.build, "build_map", no_fit)
    metres = [write_cloud(tmp_path / f"m{c}.ply", room) for c in range(2)]
    code, _, stderr = run(capsys, "calibrate", *metres, "-o", tmp_path / "o2", "--units", "mm")
    assert code == 1 and "in metres already" in stderr, stderr


def test_calibrate_refuses_depth_images_read_with_the_wrong_depth_scale(
    tmp_path, capsys, monkeypatch, scene
):
    import jaxgng.calibration.build
    from jaxgng._util.open3d import open3d

    o3d = open3d()
    folders = []
    for c, (color, depth) in enumerate(scene["images"][:2]):
        folder = tmp_path / f"cam{c}"
        folder.mkdir()
        rgb = np.ascontiguousarray((color * 255).round().astype(np.uint8))
        assert o3d.io.write_image(str(folder / "color.png"), o3d.geometry.Image(rgb))
        assert o3d.io.write_image(str(folder / "depth.png"), o3d.geometry.Image(depth))
        folders.append(folder)

    def no_fit(*args, **kwargs):
        raise AssertionError("fitted before refusing")

    monkeypatch.setattr(jaxgng.calibration.build, "build_map", no_fit)
    camera = "262.5,262.5,159.5,119.5"
    out = tmp_path / "out"
    argv = ["calibrate", *folders, "-o", out, "--rgbd", "--intrinsics", camera]
    code, _, stderr = run(capsys, *argv, "--depth-scale", "1")
    assert code == 1 and "--depth-scale 1000" in stderr, stderr
    assert not out.exists()

    truth = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"][:2]]
    monkeypatch.setattr(
        jaxgng.calibration.build, "build_map", lambda clouds, **kwargs: truth_result(clouds, truth)
    )
    code, _, stderr = run(capsys, *argv, "--no-png", "--export", "opencv,open3d")
    assert code == 0, stderr
    text = (out / "extrinsics_opencv.yml").read_text()
    assert 'name: "cam1"' in text and "image_width: 320" in text and "image_height: 240" in text
    trajectory = o3d.io.read_pinhole_camera_trajectory(str(out / "trajectory.json"))
    assert trajectory.parameters[1].intrinsic.width == 320
    np.testing.assert_allclose(
        np.linalg.inv(trajectory.parameters[1].extrinsic), truth[1], atol=1e-6
    )


def test_world_floor_without_a_floor_writes_no_exports_and_says_why(tmp_path, capsys, monkeypatch):
    import jaxgng.calibration.build
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    room = room_cloud(4000, seed=2)
    views = [write_cloud(tmp_path / f"v{c}.ply", room) for c in range(2)]

    def no_floor(clouds, **kwargs):
        # a map of 2 nodes: too small for a walkable area
        return truth_result([cloud[:1] for cloud in clouds], [np.eye(4), np.eye(4)])

    monkeypatch.setattr(jaxgng.calibration.build, "build_map", no_floor)
    out = tmp_path / "out"
    code, _, stderr = run(capsys, "calibrate", *views, "-o", out, "--world", "floor", "--no-png")
    assert code == 1 and "--world floor: no floor was found" in stderr, stderr
    assert "--gravity" in stderr and (out / "extrinsics.json").is_file()
    assert not (out / "tf_static.yaml").exists()
    assert json.loads((out / "extrinsics.json").read_text())["exports"]["formats"] == []


# --- a command's outputs are one unit ------------------------------------------------------


def _calibrate_on_truth(monkeypatch, tmp_path):
    import jaxgng.calibration.build
    from jaxgng.scenes.synthetic import demo_scene

    scene = demo_scene(n_cameras=2, seed=0)
    poses = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    views = [write_cloud(tmp_path / f"v{c}.ply", cloud) for c, cloud in enumerate(scene["clouds"])]
    monkeypatch.setattr(
        jaxgng.calibration.build, "build_map", lambda clouds, **kwargs: truth_result(clouds, poses)
    )
    return views


def test_calibrate_force_leaves_one_consistent_run_and_an_interrupt_leaves_the_last(
    tmp_path, capsys, monkeypatch
):
    import jaxgng.viz.render

    views = _calibrate_on_truth(monkeypatch, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # a user's file: never touched
    code, _, stderr = run(capsys, "calibrate", *views, "-o", out)
    assert code == 0, stderr
    first = {name: (out / name).read_bytes() for name in files(out)}
    assert "calibration.png" in first and "cameras.urdf" in first
    listed = json.loads(first["extrinsics.json"])["outputs"]
    assert sorted(listed) == sorted(set(first) - {"notes.txt"})

    # Ctrl-C while the pictures are drawn: the first run stays as it was, whole
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(jaxgng.viz.render, "render_calibration", interrupted)
        code, _, stderr = run(capsys, "calibrate", *views, "-o", out, "--force", "--seed", "1")
    assert code == 130 and stderr.strip().endswith("interrupted"), stderr
    assert {name: (out / name).read_bytes() for name in files(out)} == first

    # --force without pictures and with one export: no picture or export of the first run stays
    code, _, stderr = run(
        capsys, "calibrate", *views, "-o", out, "--force", "--no-png", "--export", "urdf"
    )
    assert code == 0, stderr
    assert files(out) == sorted(
        ["cameras.urdf", "extrinsics.json", "merged_cloud.ply", "merged_map.npz",
         "merged_map.ply", "notes.txt"]
    )  # fmt: skip
    assert (out / "notes.txt").read_text() == "mine"


def test_calibrate_into_a_new_folder_that_fails_leaves_no_folder(tmp_path, capsys, monkeypatch):
    import jaxgng.viz.render

    views = _calibrate_on_truth(monkeypatch, tmp_path)

    def broken(*args, **kwargs):
        raise OSError("the picture could not be drawn")

    monkeypatch.setattr(jaxgng.viz.render, "render_map", broken)
    code, _, stderr = run(capsys, "calibrate", *views, "-o", tmp_path / "new")
    assert code == 1 and "could not be drawn" in stderr
    assert not (tmp_path / "new").exists()


@pytest.mark.xdist_group("default_fit_50k")  # the group of tests/registration/test_pipeline.py
@pytest.mark.slow
def test_cli_calibrates_xyz_only_plys(tmp_path, capsys):
    from jaxgng import cli
    from jaxgng.io import write_cloud

    truth = rigid(23.0, [0, 0, 1], [0.2, -0.1, 0.05])  # view 1 -> view 0
    first = room_cloud(8000, seed=5)[:, :3]
    second = reg.transform_points(room_cloud(8000, seed=6)[:, :3], np.linalg.inv(truth))
    views = [
        write_cloud(tmp_path / "a.ply", first),
        write_cloud(tmp_path / "b.ply", second.astype(np.float32)),
    ]
    out = tmp_path / "calib"
    code = cli.main(["calibrate", *map(str, views), "-o", str(out), "--max-nodes", "300", "--json"])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["connected"] == [True, True]
    rotation_error, translation_error = pose_errors(np.array(summary["poses"][1]), truth)
    assert rotation_error < 2.0 and translation_error < 0.03, (rotation_error, translation_error)
    assert (out / "extrinsics.json").is_file() and (out / "merged_cloud.png").is_file()
