"""Joint dense refinement (jaxgng.calibration.joint) against the synthetic room's exact camera
poses."""

import numpy as np
import pytest

from jaxgng._util.geometry import voxel
from jaxgng.calibration.joint import JointConfig, Overlap, joint_refine, measure_overlap
from jaxgng.scenes.synthetic import demo_scene


def pose_error(pose, truth):
    delta = np.linalg.inv(truth) @ pose
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
    return angle, float(np.linalg.norm(pose[:3, 3] - truth[:3, 3]))


def nudge(pose, rng, degrees, metres):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angle = np.radians(degrees)
    motion = np.eye(4)
    motion[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    shift = rng.normal(size=3)
    motion[:3, 3] = metres * shift / np.linalg.norm(shift)
    return motion @ pose


@pytest.fixture(scope="module")
def room():
    scene = demo_scene(n_cameras=3, seed=0, noise=None)  # exact depth: the truth is the optimum
    truth = [np.linalg.inv(scene["poses"][0]) @ pose for pose in scene["poses"]]
    fine = [voxel(cloud, 0.02) for cloud in scene["clouds"]]
    return fine, truth


def test_joint_refinement_recovers_the_exact_poses_from_a_few_degrees_off(room):
    fine, truth = room
    rng = np.random.default_rng(1)
    start = [truth[0]] + [nudge(p, rng, 1.5, 0.06) for p in truth[1:]]
    for c in (1, 2):
        angle, shift = pose_error(start[c], truth[c])
        assert angle > 1.4 and shift > 0.05
    out = joint_refine(fine, start, reference=0)
    np.testing.assert_array_equal(out.poses[0], truth[0])  # the reference stays fixed
    for c in (1, 2):
        angle, shift = pose_error(out.poses[c], truth[c])
        assert angle < 0.15 and shift < 0.006, (c, angle, shift)
    assert out.cost[1] < out.cost[0] and out.steps["accepted"] >= 1
    assert out.pairs and all(0 < o <= 1 for o in out.overlap)
    assert all(r < 0.01 for r in out.residual)


def test_joint_refinement_leaves_the_truth_and_unplaced_cameras_alone(room):
    fine, truth = room
    out = joint_refine(fine, [truth[0], truth[1], None], reference=0)
    assert out.poses[2] is None and out.overlap[2] is None
    angle, shift = pose_error(out.poses[1], truth[1])
    assert angle < 0.05 and shift < 0.002, (angle, shift)
    overlap, residual = measure_overlap(fine, truth)
    assert all(0.1 < o <= 1 for o in overlap) and all(r < 0.01 for r in residual)


def test_overlap_alone_equals_measure_overlap_and_a_brute_force_count(room):
    fine, truth = room
    meter = Overlap(fine, distance=0.02, max_points=6000)
    poses = [truth[0], None, nudge(truth[2], np.random.default_rng(2), 3.0, 0.05)]
    for trial in (truth, poses):
        np.testing.assert_array_equal(
            np.array(meter(trial), float), np.array(measure_overlap(fine, trial)[0], float)
        )
    # Camera 2 against camera 0 alone, by brute force over every point pair.
    source = fine[2][:, :3][:: -(-len(fine[2]) // 6000)].astype(np.float64)
    moved = source @ (np.linalg.inv(poses[0]) @ poses[2])[:3, :3].T
    moved += (np.linalg.inv(poses[0]) @ poses[2])[:3, 3]
    target = fine[0][:, :3].astype(np.float64)
    nearest = np.concatenate(
        [
            np.min(((block[:, None, :] - target[None]) ** 2).sum(-1), axis=1)
            for block in np.array_split(moved, -(-len(moved) // 200))
        ]
    )
    assert meter(poses)[2] == pytest.approx(np.mean(nearest <= 0.02**2), abs=1e-9)
    assert meter(poses)[1] is None and Overlap(fine[:1])([truth[0]]) == [None]
    with pytest.raises(ValueError, match="pair up"):
        meter(truth[:2])


def test_joint_config_and_arguments_are_checked(room):
    fine, truth = room
    with pytest.raises(ValueError, match="distances"):
        JointConfig(distances=(0.02, -1))
    with pytest.raises(ValueError, match="iterations"):
        JointConfig(iterations=0)
    with pytest.raises(ValueError, match="color_weight"):
        JointConfig(color_weight=1.5)
    with pytest.raises(ValueError, match="reference"):
        joint_refine(fine, [None, truth[1], truth[2]], reference=0)
    with pytest.raises(ValueError, match="pair up"):
        joint_refine(fine[:2], truth, reference=0)
    with pytest.raises(TypeError, match="JointConfig"):
        joint_refine(fine, truth, config={"iterations": 3})


def test_joint_refinement_converges_from_several_degrees_off(room):
    # slambook's cycle-checked poses start up to 5 deg / 27 cm off (Table 7, session 9)
    fine, truth = room
    rng = np.random.default_rng(7)
    start = [truth[0]] + [nudge(p, rng, 4.0, 0.12) for p in truth[1:]]
    out = joint_refine(fine, start, reference=0)
    for c in (1, 2):
        angle, shift = pose_error(out.poses[c], truth[c])
        assert angle < 0.15 and shift < 0.006, (c, angle, shift)
    assert out.steps["accepted"] <= 3 * JointConfig().iterations


def test_extrapolated_steps_follow_a_shrinking_direction_only():
    from jaxgng.calibration.joint import _steps_to_try

    step = np.array([1.0, 0, 0, 2.0, 0, 0]) * 1e-3
    assert len(_steps_to_try(step, None)) == 1
    # the same direction, shrunk by 0.8: the geometric tail 1 / (1 - 0.8) = 5 is capped at 4
    first, plain = _steps_to_try(0.8 * step, step)
    np.testing.assert_allclose(first, 4.0 * 0.8 * step)
    np.testing.assert_array_equal(plain, 0.8 * step)
    first, _ = _steps_to_try(0.5 * step, step)
    np.testing.assert_allclose(first, 2.0 * 0.5 * step)
    turned = np.array([0, 1.0, 0, 0, 2.0, 0]) * 1e-3
    assert len(_steps_to_try(turned, step)) == 1  # another direction: no extrapolation
    assert len(_steps_to_try(1.2 * step, step)) == 1  # growing: no extrapolation


def test_joint_convergence_options_are_checked():
    with pytest.raises(ValueError, match="overlap_loss"):
        JointConfig(overlap_loss=1.0)
    with pytest.raises(ValueError, match="min_step"):
        JointConfig(min_step=-1.0)
