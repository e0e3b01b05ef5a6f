"""What a calibration can be trusted for: the floor's world frame, the residuals and overlaps that
calibration.png draws, and the length units of a cloud."""

import math

import numpy as np
import pytest
from matplotlib.image import imread
from scipy.spatial import cKDTree

from jaxgng._util.geometry import voxel
from jaxgng.analysis.walkable import floor_frame, walkable_area
from jaxgng.calibration.residuals import calibration_residuals
from jaxgng.calibration.result import MultiViewResult, merge_outputs
from jaxgng.io.units import cloud_extent, guess_units, to_metres
from jaxgng.viz.render import VERDICT_COLOURS, render_calibration


def truth_result(scene, poses=None, cameras=None, spacing=0.08):
    """A MultiViewResult with the scene's true poses (camera -> camera 0) and coarse maps: each
    camera's cloud voxel-averaged at ``spacing``, edges between near nodes."""
    if poses is None:
        poses = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    maps = []
    for cloud in scene["clouds"]:
        nodes = voxel(cloud, spacing)
        pairs = cKDTree(nodes[:, :3]).query_pairs(1.6 * spacing, output_type="ndarray")
        maps.append((nodes, pairs.astype(np.int32)))
    cloud, nodes, edges, owner = merge_outputs(scene["clouds"], maps, poses, spacing)
    if cameras is None:
        cameras = [{"status": "reference" if c == 0 else "placed"} for c in range(len(poses))]
    return MultiViewResult(
        poses=poses,
        connected=[p is not None for p in poses],
        reference=0,
        merged_cloud=cloud,
        merged_nodes=nodes,
        merged_edges=edges,
        node_camera=owner,
        seconds={},
        registration={},
        pairs=[],
        merges=[],
        groups=[],
        greedy_poses=None,
        refine="verified",
        maps=maps,
        cameras=cameras,
    )


@pytest.fixture(scope="module")
def scene():
    from jaxgng.scenes.synthetic import demo_scene

    return demo_scene(n_cameras=4, seed=0)


# --- the world frame on the floor ------------------------------------------------------------


def test_floor_frame_known_answer():
    # a camera 1.5 m above the floor, level, looking forward (OpenCV axes: up is -y)
    world = floor_frame((0.0, -1.0, 0.0), -1.5)
    np.testing.assert_allclose(world[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-15)
    np.testing.assert_allclose(world @ [0, 0, 0, 1], [0, 0, 1.5, 1], atol=1e-15)  # the camera
    np.testing.assert_allclose(world @ [0, 1.5, 2, 1], [2, 0, 0, 1], atol=1e-15)  # floor ahead
    np.testing.assert_allclose(world @ [1, 1.5, 0, 1], [0, -1, 0, 1], atol=1e-15)  # right: -y
    # looking straight down: x is the camera's right laid on the floor
    down = floor_frame((0.0, 0.0, -1.0), -2.0)
    np.testing.assert_allclose(down[0, :3], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(down @ [0, 0, 2, 1], [0, 0, 0, 1], atol=1e-15)
    # under another camera
    camera = np.eye(4)
    camera[:3, 3] = (2.0, 0.0, 1.0)
    np.testing.assert_allclose(
        floor_frame((0, -1, 0), -1.5, camera=camera) @ [2, 1.5, 1, 1], [0, 0, 0, 1]
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (((0, 0, 0), 0.0), "non-zero"),
        (((0, -1, 0), float("nan")), "no floor found"),
        (((0, -1, 0), "low"), "finite number"),
    ],
)
def test_floor_frame_refuses_bad_input(args, message):
    with pytest.raises(ValueError, match=message):
        floor_frame(*args)


@pytest.mark.parametrize("given", ["estimated", "gravity"])
def test_world_frame_of_the_synthetic_room_has_the_floor_at_zero_and_z_up(scene, given):
    result = truth_result(scene)
    to_reference = np.linalg.inv(scene["poses"][0])  # true world -> camera 0
    true_up = to_reference[:3, :3] @ scene["up"]
    gravity = -true_up if given == "gravity" else None
    walk = walkable_area(result.merged_nodes, result.merged_edges, gravity=gravity)
    world = floor_frame(walk.up, walk.floor_height)
    # up within 1 degree
    angle = np.degrees(np.arccos(np.clip(world[2, :3] @ true_up, -1, 1)))
    assert angle < 1.0, angle
    # the floor (true z = 0) at z = 0 within 1 cm, all over the room's free floor
    from jaxgng.scenes.synthetic import free_floor_mask

    rng = np.random.default_rng(0)
    xy = rng.uniform((0.2, 0.2), (4.8, 3.8), (2000, 2))
    xy = xy[free_floor_mask(xy)]
    floor = np.concatenate([xy, np.zeros((len(xy), 1)), np.ones((len(xy), 1))], axis=1)
    heights = (world @ to_reference @ floor.T)[2]
    assert np.abs(heights).max() < 0.01, np.abs(heights).max()
    # the origin is on the floor under the reference camera, its height the camera's
    camera = world @ [0, 0, 0, 1]
    np.testing.assert_allclose(camera[:2], 0, atol=1e-9)
    assert camera[2] == pytest.approx(scene["poses"][0][2, 3], abs=0.01)
    # x is the camera's view direction laid on the floor
    forward = world[:3, :3] @ [0, 0, 1]
    assert forward[1] == pytest.approx(0, abs=1e-9) and forward[0] > 0


# --- residuals and the picture ---------------------------------------------------------------


def test_residuals_are_small_for_true_poses_and_show_a_5_cm_error(scene):
    result = truth_result(scene)
    good = calibration_residuals(result, scene["clouds"])
    assert all(r < 0.008 for r in good.residual_m), good.residual_m
    assert (
        np.allclose(np.diag(good.overlap), 1) and (good.overlap[~np.eye(4, dtype=bool)] > 0.3).all()
    )

    shifted = [p.copy() for p in result.poses]
    shifted[2][:3, 3] += 0.05 * np.array([1.0, 1.0, 1.0]) / math.sqrt(3)  # camera 2, 5 cm off
    bad = calibration_residuals(truth_result(scene, shifted), scene["clouds"])
    others = [bad.residual_m[c] for c in (0, 1, 3)]
    assert bad.residual_m[2] > 0.015 and bad.residual_m[2] > 3 * max(others), bad.residual_m
    # per point: camera 2's points lie a few cm from the others' surfaces
    seen = bad.distance[2][np.isfinite(bad.distance[2])]
    assert np.percentile(seen, 75) > 0.025

    # a camera not placed has no points, NaN overlaps, no residual
    missing = [result.poses[0], result.poses[1], None, result.poses[3]]
    partial = calibration_residuals(truth_result(scene, missing), scene["clouds"])
    assert partial.points[2] is None and partial.residual_m[2] is None
    assert np.isnan(partial.overlap[2]).all() and np.isnan(partial.overlap[:, 2]).all()
    # without clouds it compares the map nodes
    coarse = calibration_residuals(result)
    assert all(r < 0.03 for r in coarse.residual_m), coarse.residual_m
    with pytest.raises(ValueError, match="one cloud per camera"):
        calibration_residuals(result, scene["clouds"][:2])


def test_render_calibration_draws_headless(scene, tmp_path):
    poses = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    poses[3] = None
    cameras = [
        {"status": "reference"},
        {"status": "placed"},
        {"status": "placed"},
        {"status": "ambiguous", "reason": "ambiguous: two poses 180 deg apart score alike"},
    ]
    result = truth_result(scene, poses, cameras)
    to_reference = np.linalg.inv(scene["poses"][0])
    up = to_reference[:3, :3] @ scene["up"]
    world = floor_frame(up, to_reference[:3, 3] @ up)
    path = render_calibration(
        tmp_path / "calibration.png",
        result,
        scene["clouds"],
        intrinsics=scene["intrinsics"],
        world=world,
        size=(1200, 700),
    )
    image = imread(path)
    assert image.shape[:2] == (700, 1200)
    orange = np.array([int(VERDICT_COLOURS["ambiguous"][i : i + 2], 16) / 255 for i in (1, 3, 5)])
    assert (np.abs(image[..., :3] - orange).max(-1) < 0.08).any()  # the ambiguous camera's line
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.png"]
    # in the reference camera's frame, without clouds
    render_calibration(tmp_path / "maps.png", result, size=(900, 600))
    with pytest.raises(ValueError, match="end in .png"):
        render_calibration(tmp_path / "c.jpg", result)
    with pytest.raises(ValueError, match="one name per camera"):
        render_calibration(tmp_path / "c.png", result, names=["a"])


# --- units -----------------------------------------------------------------------------------


def test_units_are_told_from_the_extent():
    from jaxgng.scenes.synthetic import room_cloud

    room = room_cloud(3000, seed=0)  # 5 x 4 x 2.6 m
    assert 3.5 < cloud_extent(room) <= 5.0  # the 1st-99th percentile of x
    assert guess_units(room) == "m"
    millimetres = room.copy()
    millimetres[:, :3] *= 1000
    assert guess_units(millimetres) == "mm"
    scaled = room.copy()
    scaled[:, :3] *= 100
    assert guess_units(scaled) == "cm"
    np.testing.assert_allclose(to_metres(scaled, "cm")[:, :3], room[:, :3], rtol=1e-6)
    np.testing.assert_array_equal(to_metres(scaled, "cm")[:, 3:], room[:, 3:])
    # a few stray far points do not make a room look like millimetres
    stray = np.concatenate([room[:, :3], np.full((10, 3), 5000.0, np.float32)])
    assert guess_units(stray) == "m"
    with pytest.raises(ValueError, match="units must be one of"):
        to_metres(room, "km")
