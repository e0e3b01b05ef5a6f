"""The jaxgng command line end to end: demo, calibrate, fit, register, and its error messages."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxgng.cli import main


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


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


@pytest.fixture(scope="module")
def scene():
    from jaxgng.scenes.synthetic import demo_scene

    return demo_scene(n_cameras=4, seed=0)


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


@pytest.mark.xdist_group("demo_scene_4")  # tests/test_multiview.py fits the same clouds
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


def test_fit_then_register_the_saved_map(tmp_path, capsys):
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    cloud = write_cloud(tmp_path / "room.ply", room_cloud(5000, seed=1))
    out, png = tmp_path / "room.npz", tmp_path / "room.png"
    code, stdout, _ = run(
        capsys, "fit", cloud, "-o", out, "--png", png, "--max-nodes", 150, "--json"
    )
    assert code == 0
    summary = json.loads(stdout)
    assert 2 < summary["nodes"] <= 150 and out.is_file() and png.is_file()
    assert summary["quantization_error_m"] > 0

    code, stdout, _ = run(capsys, "register", out, out, "--json")
    assert code == 0
    result = json.loads(stdout)
    assert result["success"] and result["fitness"] > 0.9
    np.testing.assert_allclose(result["transform"], np.eye(4), atol=1e-3)
    code, stdout, _ = run(capsys, "register", out, out, "--refinement", "colored_icp", "--json")
    assert code == 0 and json.loads(stdout)["refinement"] == "colored_icp"
    code, _, stderr = run(capsys, "register", out, out, "--refinement", "icp")
    assert code == 2 and "--refinement" in stderr

    code, stdout, _ = run(capsys, "fit", cloud, "-o", out, "--max-nodes", 150)
    assert code == 1
    code, stdout, _ = run(capsys, "fit", cloud, "-o", out, "--max-nodes", 150, "--force")
    assert code == 0 and "nodes" in stdout


@pytest.mark.parametrize(
    "argv, code, message",
    [
        ([], 2, "required"),
        (["explode"], 2, "invalid choice"),
        (["fit", "missing.ply", "-o", "m.npz"], 1, "does not exist"),
        (["fit", "{cloud}", "-o", "m.txt"], 1, "ends in .npz"),
        (["fit", "{cloud}", "-o", "{existing}"], 1, "exists; pass --force"),
        (["fit", "{cloud}", "-o", "m.npz", "--seed", "-3"], 2, "seeds are >= 0"),
        (["fit", "{cloud}", "-o", "m.npz", "--seed", "9223372036854775808"], 2, "<= 4294967295"),
        (["fit", "{cloud}", "-o", "m.npz", "--seed", "4294967296"], 2, "<= 4294967295"),
        (["fit", "{cloud}", "-o", "m.npz", "--max-nodes", "lots"], 2, "whole number"),
        (["fit", "{garbage}", "-o", "m.npz"], 1, "cannot read cloud"),
        (["fit", "{folder}", "-o", "m.npz"], 1, "is a folder"),
        (["register", "{existing}", "{cloud}"], 1, "cannot read map"),
        (["calibrate", "{cloud}", "-o", "out"], 1, "at least two"),
        (["calibrate", "{folder}", "{folder}", "-o", "out", "--rgbd"], 1, "--intrinsics"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "{existing}"], 1, "is a file"),
        (["demo", "--cameras", "0"], 2, "positive"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference", "2"], 1, "only 2 views"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference", "big"], 2, "'largest'"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--workers", "0"], 2, "positive"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--export", "ros"], 2, "ros: give a"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--units", "km"], 2, "invalid choice"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--frame-prefix", "a b"], 2, "frame"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference-frame", "/a"], 2, "frame"),
        (
            ["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference-frame", "c_1"],
            1,
            "is the frame of camera 1",
        ),
        (["demo", "-o", "out", "--world", "sky"], 2, "invalid choice"),
        (["demo", "-o", "out", "--export", "urdf,kalibr,x"], 2, "unknown export format(s) x"),
    ],
)
def test_user_mistakes_get_a_message_and_an_exit_code(tmp_path, capsys, argv, code, message):
    files = {
        "cloud": tmp_path / "c.ply",
        "existing": tmp_path / "old.npz",
        "garbage": tmp_path / "bad.ply",
        "folder": tmp_path / "dir",
    }
    files["cloud"].write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
        "property float y\nproperty float z\nend_header\n0 0 0\n"
    )
    files["existing"].write_bytes(b"not a map")
    files["garbage"].write_bytes(b"\x00\x01 nothing")
    files["folder"].mkdir()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        got, out, err = run(capsys, *[a.format(**files) for a in argv])
    finally:
        os.chdir(cwd)
    assert got == code, err
    assert message in err
    assert files["existing"].read_bytes() == b"not a map"
    assert not (tmp_path / "m.npz").exists() and not (tmp_path / "out").exists()


def test_fit_drops_nan_rows_once_and_every_step_uses_the_rest(tmp_path, capsys):
    from jaxgng._util.open3d import open3d
    from jaxgng.io import load_map
    from jaxgng.scenes.synthetic import room_cloud

    cloud = room_cloud(5000, seed=1).astype(np.float64)  # the size bucket fitted above
    cloud[[5, 77, 1000, 2500, 4999], [0, 1, 2, 0, 1]] = [np.nan, np.inf, np.nan, -np.inf, np.nan]
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[:, :3]))
    pcd.colors = o3d.utility.Vector3dVector(cloud[:, 3:])
    path = tmp_path / "holes.ply"
    assert o3d.io.write_point_cloud(str(path), pcd)
    out = tmp_path / "holes.npz"
    code, stdout, stderr = run(capsys, "fit", path, "-o", out, "--max-nodes", 150, "--json")
    assert code == 0, stderr
    assert "dropped 5 of 5000 points holding NaN or Inf" in stderr
    summary = json.loads(stdout)
    assert summary["points"] == 4995 and np.isfinite(summary["quantization_error_m"])
    assert np.all(np.isfinite(np.asarray(load_map(out).weights)))


def test_register_refuses_mixed_colour_inputs_before_fitting(tmp_path, capsys, monkeypatch):
    import jaxgng
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    def no_fit(*args, **kwargs):
        raise AssertionError("fitted before refusing")

    monkeypatch.setattr(jaxgng, "fit", no_fit)
    cloud = room_cloud(4000, seed=3)
    coloured = write_cloud(tmp_path / "rgb.ply", cloud)
    plain = write_cloud(tmp_path / "xyz.ply", cloud[:, :3])
    code, _, stderr = run(capsys, "register", coloured, plain)
    assert code == 1 and "both have colours or both have none" in stderr, stderr


def test_the_loser_of_a_race_for_an_output_is_told_about_force(tmp_path, capsys, monkeypatch):
    import jaxgng
    from jaxgng.gng.fitting import FitInfo
    from jaxgng.gng.state import GNGState
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    out = tmp_path / "m.npz"

    def fit_while_another_process_writes(points, **kwargs):
        out.write_bytes(b"written by another process")
        m = 8
        state = GNGState(
            weights=np.asarray(points[:m], np.float32),
            error=np.zeros(m, np.float32),
            active=np.ones(m, bool),
            edges=np.zeros((m, m), bool),
            fresh=np.zeros(m, bool),
        )
        return state, FitInfo(epochs=1, nodes=m, reached_capacity=False, n_points=len(points))

    monkeypatch.setattr(jaxgng, "fit", fit_while_another_process_writes)
    cloud = write_cloud(tmp_path / "c.ply", room_cloud(4000, seed=4))
    code, _, stderr = run(capsys, "fit", cloud, "-o", out)
    assert code == 1 and "--force" in stderr and "overwrite=True" not in stderr, stderr
    assert str(out) in stderr
    assert out.read_bytes() == b"written by another process"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.ply", "m.npz"]


def test_python_dash_m_jaxgng_runs_as_a_program(tmp_path):
    ok = subprocess.run(
        [sys.executable, "-m", "jaxgng", "--help"], capture_output=True, text=True, timeout=120
    )
    assert ok.returncode == 0 and "calibrate" in ok.stdout
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxgng",
            "fit",
            str(tmp_path / "no.ply"),
            "-o",
            str(tmp_path / "m.npz"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 1
    assert "does not exist" in bad.stderr and "Traceback" not in bad.stderr


def test_fit_continues_a_saved_map(tmp_path, capsys):
    import jaxgng
    from jaxgng.io import load_map, write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    room = room_cloud(16000, seed=1)  # x spans 0 .. 4 m
    first = write_cloud(tmp_path / "first.ply", room[room[:, 0] < 2.5])
    later = room[room[:, 0] > 1.5]  # the camera moved: part old ground, part new
    second = write_cloud(tmp_path / "second.ply", later)
    old = tmp_path / "first.npz"
    assert run(capsys, "fit", first, "-o", old, "--max-nodes", 150)[0] == 0
    new = tmp_path / "second.npz"
    code, stdout, _ = run(capsys, "fit", second, "-o", new, "--init", old, "--seed", 3, "--json")
    assert code == 0  # --max-nodes defaults to the map's capacity
    summary = json.loads(stdout)
    assert summary["continued_from"] == str(old) and 2 < summary["nodes"] <= 150
    state, meta = load_map(new, return_meta=True)
    assert meta["continued_from"] == str(old) and meta["max_nodes"] == 150
    # the command's map is the library's, bit for bit
    cloud = jaxgng.io.read_cloud(second)
    want = jaxgng.fit(cloud, seed=3, config=jaxgng.GNGConfig(max_nodes=150), init=load_map(old))
    for got, expected in zip(jax_leaves(state), jax_leaves(want)):
        np.testing.assert_array_equal(got, expected)

    # mistakes: each named before any fit, nothing written
    bad = tmp_path / "bad.npz"
    for argv, message in [
        (["--init", tmp_path / "missing.npz"], "does not exist"),
        (["--init", first], "(.npz)"),
        (["--init", old, "--max-nodes", 200], "--max-nodes 150"),
    ]:
        code, _, stderr = run(capsys, "fit", second, "-o", bad, *argv)
        assert code != 0 and message in stderr, (argv, stderr)
        assert not bad.exists()
    (tmp_path / "junk.npz").write_bytes(b"not a map")
    code, _, stderr = run(capsys, "fit", second, "-o", bad, "--init", tmp_path / "junk.npz")
    assert code != 0 and "--init" in stderr and not bad.exists()
    xyz = write_cloud(tmp_path / "xyz.ply", later[:, :3])
    code, _, stderr = run(capsys, "fit", xyz, "-o", bad, "--init", old)
    assert code != 0 and "features" in stderr and not bad.exists()


def jax_leaves(state):
    import jax

    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(state)]


# --- exports, the world frame, units: build_map replaced by the scene's true poses ------------


def truth_result(clouds, poses, spacing=0.08):
    """What build_map would return for these poses: maps of voxel nodes with near-node edges."""
    from scipy.spatial import cKDTree

    from jaxgng._util.geometry import voxel
    from jaxgng.calibration.result import MultiViewResult, merge_outputs

    maps = []
    for cloud in clouds:
        nodes = voxel(np.asarray(cloud, np.float32), spacing)
        pairs = cKDTree(nodes[:, :3]).query_pairs(1.6 * spacing, output_type="ndarray")
        maps.append((nodes, pairs.astype(np.int32).reshape(-1, 2)))
    merged, nodes, edges, owner = merge_outputs(clouds, maps, poses, spacing)
    return MultiViewResult(
        poses=poses,
        connected=[p is not None for p in poses],
        reference=0,
        merged_cloud=merged,
        merged_nodes=nodes,
        merged_edges=edges,
        node_camera=owner,
        seconds={"total": 0.0},
        registration={},
        pairs=[],
        merges=[],
        groups=[[c for c, p in enumerate(poses) if p is not None]],
        greedy_poses=None,
        refine="verified",
        maps=maps,
        cameras=[
            {"status": "reference" if c == 0 else "placed", "reason": ""} for c in range(len(poses))
        ],
    )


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
