"""The verified strategy on a room whose middle is symmetric: the truth or nothing, never a flip."""

import numpy as np
import pytest

from jaxgng._util.geometry import voxel
from jaxgng.calibration.build import MapOptions, build_map
from jaxgng.calibration.candidates import VerificationConfig
from jaxgng.registration.local_stage import evaluate
from jaxgng.scenes.synthetic import SYMMETRIC_CENTRE, symmetric_scene

pytestmark = pytest.mark.xdist_group("symmetric_scene")


def pose_error(pose, truth):
    delta = np.linalg.inv(truth) @ pose
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
    return angle, float(np.linalg.norm(pose[:3, 3] - truth[:3, 3]))


def turned_about_table(degrees):
    """f64[4, 4] world motion: a turn about the table's vertical axis."""
    cx, cy = SYMMETRIC_CENTRE
    angle = np.radians(degrees)
    turn = np.eye(4)
    turn[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    to_axis, back = np.eye(4), np.eye(4)
    to_axis[:2, 3], back[:2, 3] = [-cx, -cy], [cx, cy]
    return back @ turn @ to_axis


@pytest.fixture(scope="module")
def room():
    scene = symmetric_scene(n_cameras=4, seed=0)
    return scene, build_map(scene["clouds"], seed=0)


def test_the_flipped_poses_fit_the_geometry_better_than_the_truth(room):
    scene, _ = room
    clouds, poses = scene["clouds"], scene["poses"]
    fine = [voxel(voxel(c, 0.01), 0.02) for c in clouds]
    for s, t, flip in ((0, 1, 90), (0, 2, 180), (1, 3, 180)):
        truth = np.linalg.inv(poses[t]) @ poses[s]
        flipped = np.linalg.inv(poses[t]) @ turned_about_table(flip) @ poses[s]
        true_fitness = evaluate(fine[s], fine[t], truth, 0.03)[0]
        flip_fitness = evaluate(fine[s], fine[t], flipped, 0.03)[0]
        assert flip_fitness > 1.5 * true_fitness, (s, t, flip_fitness, true_fitness)


def test_every_camera_is_placed_at_the_truth_or_not_at_all(room):
    scene, result = room
    ref = result.reference
    placed = 0
    for c, pose in enumerate(result.poses):
        row = result.cameras[c]
        if pose is None:
            assert row["status"] in ("ambiguous", "contradicted", "unconnected") and row["reason"]
            continue
        placed += 1
        truth = np.linalg.inv(scene["poses"][ref]) @ scene["poses"][c]
        angle, shift = pose_error(pose, truth)
        assert angle < 0.5 and shift < 0.02, (c, angle, shift)
        assert row["status"] in ("reference", "placed") and row["reason"] == ""
        assert row["contradiction"] <= VerificationConfig().max_contradiction * 1.5
    assert placed == 4
    assert result.refine == "verified" and result.greedy_poses is None
    assert {row["origin"] for row in result.pairs} <= {"ransac", "sweep", None}


def test_the_paper_greedy_merging_places_a_flip_there(room):
    scene, result = room
    greedy = build_map(scene["clouds"], seed=0, options=MapOptions.paper(), maps=result.maps)
    ref = greedy.reference
    worst = max(
        pose_error(pose, np.linalg.inv(scene["poses"][ref]) @ scene["poses"][c])[0]
        for c, pose in enumerate(greedy.poses)
        if pose is not None
    )
    assert worst > 45.0  # the premise: a method that trusts fitness is confidently wrong here


def looking_down(x, y, z, yaw_deg):
    """f64[4, 4] camera-to-world pose of a camera at (x, y, z) looking straight down, its image
    x axis turned by ``yaw_deg`` about the vertical."""
    yaw = np.radians(yaw_deg)
    right = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    forward = np.array([0.0, 0.0, -1.0])
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, np.cross(forward, right), forward], axis=1)
    pose[:3, 3] = [x, y, z]
    return pose


def test_a_view_of_a_room_symmetric_all_through_is_ambiguous_not_placed():
    # two cameras above a square table in a room with nothing else: turned by 90 degrees about
    # the table's axis, the second camera sees exactly what it sees now, so four poses fit alike
    from jaxgng.io import rgbd_to_cloud
    from jaxgng.scenes.synthetic import DEMO_INTRINSICS, render_rgbd, symmetric_room_mesh

    mesh = symmetric_room_mesh(periphery=False)
    cx, cy = SYMMETRIC_CENTRE
    poses = [looking_down(cx, cy, 2.4, 0.0), looking_down(cx + 0.2, cy + 0.1, 2.2, 30.0)]
    clouds = []
    for pose in poses:
        colour, depth = render_rgbd(mesh, DEMO_INTRINSICS, pose, noise=None)
        clouds.append(rgbd_to_cloud(colour, depth, DEMO_INTRINSICS))
    result = build_map(clouds, seed=0, reference=0)
    row = result.cameras[1]
    assert result.poses[1] is None, (row, pose_error(result.placement_poses[1], poses[1]))
    assert row["status"] == "ambiguous" and row["reason"].startswith("ambiguous: two poses")
    assert result.connected == [True, False]


def test_a_register_fn_gives_the_candidates_and_the_lonely_camera_is_reported():
    from tests.helpers import oracle_register, strip_cameras

    order = [4, 2, 0, 3, 1]
    clouds, truths = strip_cameras(0, order)
    calls = []

    def counting(source, target, seed):
        calls.append(seed)
        return oracle_register(source, target, seed)

    result = build_map(
        clouds,
        maps=[(c, np.zeros((0, 2), np.int32)) for c in clouds],
        voxel_size=0.0,
        fine_voxel=0.0,
        register_fn=counting,
        workers=1,
        viewpoints=[None] * len(clouds),  # random points: no camera's view
    )
    lonely = order.index(4)
    ref = result.reference
    assert ref != lonely and len(calls) == 2 * 10  # both directions of every pair
    for c, pose in enumerate(result.poses):
        if c == lonely:
            assert pose is None and result.cameras[c]["status"] == "unconnected"
            continue
        angle, shift = pose_error(pose, np.linalg.inv(truths[ref]) @ truths[c])
        assert angle < 0.05 and shift < 0.005, (c, angle, shift)
    assert not any(row["sees_free_space"] for row in result.cameras)  # random points, no view


@pytest.mark.parametrize(
    "field, value",
    [
        ("ransac_modes", 0),
        ("ransac_iterations", 0),
        ("ransac_iterations", 2.5),
        ("refined", True),
        ("sweep_modes", -1),
        ("max_contradiction", 1.5),
        ("distance", 0.0),
    ],
)
def test_a_bad_verification_option_is_refused_naming_it(field, value):
    with pytest.raises(ValueError, match=field):
        VerificationConfig(**{field: value})


def test_the_placement_does_not_depend_on_the_threads(room):
    scene, result = room
    runs = [
        build_map(scene["clouds"], seed=0, maps=result.maps, workers=workers) for workers in (1, 3)
    ]
    for run in runs:
        assert run.reference == result.reference
        for got, want in zip(run.placement_poses, result.placement_poses):
            assert (got is None) == (want is None)
            if got is not None:
                np.testing.assert_array_equal(got, want)
        for got, want in zip(run.poses, result.poses):
            np.testing.assert_array_equal(got, want)
        assert [row["status"] for row in run.cameras] == [row["status"] for row in result.cameras]
        assert [row["runner_up"] for row in run.cameras] == [
            row["runner_up"] for row in result.cameras
        ]
