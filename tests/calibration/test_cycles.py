"""Cycle consistency (jaxgng.calibration.cycles): a flipped pair with the higher fitness loses the
cycle."""

from types import SimpleNamespace

import numpy as np
import pytest

from jaxgng.calibration.build import build_map
from jaxgng.calibration.cycles import Hypothesis, agreeing_cameras, choose_poses


def rotation_about(axis, degrees):
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angle = np.radians(degrees)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rigid(axis, degrees, shift):
    transform = np.eye(4)
    transform[:3, :3] = rotation_about(axis, degrees)
    transform[:3, 3] = shift
    return transform


TRUTH = [
    np.eye(4),
    rigid([0, 0, 1], 40, [1.0, 0.2, 0.0]),
    rigid([0, 1, 0], -30, [0.5, 1.0, 0.3]),
    rigid([1, 1, 0], 25, [-0.4, 0.8, 1.0]),
]
FLIP = rigid([0, 0, 1], 180, [2.0, 0.0, 0.0])  # the 180-degree twin of a symmetric room


def relative(s, t):
    """The true source -> target transform (X_t = T X_s)."""
    return np.linalg.inv(TRUTH[t]) @ TRUTH[s]


def exact_hypotheses(fitness=0.5):
    return [
        Hypothesis(s, t, relative(s, t), fitness, True)
        for s in range(4)
        for t in range(4)
        if s != t
    ]


def flipped_pair(hypotheses, s=1, t=0, fitness=0.9):
    """Replace both registrations of the pair (s, t) by a flip of higher fitness, and keep the
    true pose as a weaker, failed hypothesis (a lower-ranked RANSAC hypothesis)."""
    kept = [h for h in hypotheses if {h.source, h.target} != {s, t}]
    wrong = FLIP @ relative(s, t)
    kept.append(Hypothesis(s, t, wrong, fitness, True))
    kept.append(Hypothesis(t, s, np.linalg.inv(wrong), fitness, True))
    kept.append(Hypothesis(s, t, relative(s, t), 0.2, False))
    return kept


def assert_true_pose(pose, c):
    np.testing.assert_allclose(pose, relative(c, 0), atol=1e-9)


def test_every_pair_consistent_places_every_camera_confirmed():
    chosen = choose_poses(4, exact_hypotheses())
    for c in range(4):
        assert_true_pose(chosen.poses[c], c)
    assert chosen.confirmed == [True] * 4
    assert chosen.agreeing[1] == [0, 2, 3]


def test_a_flip_that_wins_its_pair_loses_the_cycle():
    hypotheses = flipped_pair(exact_hypotheses())
    # the flip is the pair's best registration: the paper's "highest fitness" picks it
    best = max((h for h in hypotheses if {h.source, h.target} == {0, 1}), key=lambda h: h.fitness)
    assert not np.allclose(best.transform, relative(best.source, best.target), atol=1e-3)
    chosen = choose_poses(4, hypotheses)
    for c in range(4):
        assert_true_pose(chosen.poses[c], c)
    assert chosen.confirmed[1]
    assert 0 not in chosen.agreeing[1] or np.allclose(chosen.poses[1], relative(1, 0))


def test_a_camera_seen_only_through_a_flip_with_a_contradiction_is_not_placed():
    # camera 3 has one successful registration (a flip from camera 0) and one from camera 1 that
    # disagrees with it: neither path is confirmed, and a contradicted pose is never guessed
    hypotheses = [h for h in exact_hypotheses() if 3 not in (h.source, h.target)]
    hypotheses.append(Hypothesis(3, 0, FLIP @ relative(3, 0), 0.9, True))
    hypotheses.append(Hypothesis(3, 1, relative(3, 1), 0.4, True))
    chosen = choose_poses(4, hypotheses)
    assert chosen.poses[3] is None or np.allclose(chosen.poses[3], relative(3, 0), atol=1e-9)
    assert chosen.poses[3] is None  # 1 agrees with nobody else about 3, 0 contradicts it


def test_failed_registrations_that_agree_place_nothing_without_an_accepted_one():
    # camera 3's registrations all fail the verdict, and two of them agree with each other: a
    # view that resembles a real part of the scene (a ball on the room's sphere) does that too
    hypotheses = [h for h in exact_hypotheses() if 3 not in (h.source, h.target)]
    wrong = rigid([0, 1, 0], 60, [0.3, 0.0, 0.5])  # consistent, and wrong
    hypotheses.append(Hypothesis(3, 0, wrong @ relative(3, 0), 0.1, False))
    hypotheses.append(Hypothesis(3, 2, relative(0, 2) @ wrong @ relative(3, 0), 0.1, False))
    assert choose_poses(4, hypotheses).poses[3] is None


def test_two_near_misses_that_agree_place_the_camera_unless_an_accepted_one_disagrees():
    # camera 3 overlaps the others weakly: its registrations match 25 % of its nodes, under the
    # verdict's 30 %, and two of them agree (the slambook set's first view, in two seeds)
    hypotheses = [h for h in exact_hypotheses() if 3 not in (h.source, h.target)]
    hypotheses.append(Hypothesis(3, 0, relative(3, 0), 0.25, False))
    hypotheses.append(Hypothesis(3, 2, relative(3, 2), 0.25, False))
    chosen = choose_poses(4, hypotheses)
    assert_true_pose(chosen.poses[3], 3)
    assert chosen.confirmed[3] and chosen.agreeing[3] == [0, 2]
    # only accepted registrations place a camera when near misses are switched off
    assert choose_poses(4, hypotheses, near_miss_fitness=float("inf")).poses[3] is None
    # one near miss alone is not enough
    assert choose_poses(4, hypotheses[:-1]).poses[3] is None
    # an accepted registration against them: the near misses place nothing (the accepted one
    # then stands alone, as it would without them)
    against = rigid([0, 0, 1], 90, [0.5, 0.0, 0.0]) @ relative(3, 1)
    contradicted = hypotheses + [Hypothesis(3, 1, against, 0.4, True)]
    chosen = choose_poses(4, contradicted)
    np.testing.assert_allclose(chosen.poses[3], relative(1, 0) @ against, atol=1e-9)
    assert not chosen.confirmed[3]


def test_a_weak_registration_confirmed_through_an_accepted_one_places_the_camera():
    # the weak registration 3 -> 0 (fitness under the verdict) is confirmed by the accepted
    # 3 -> 2: the cycle 3 -> 0 -> 2 -> 3 closes, and camera 3 is placed, confirmed
    hypotheses = [h for h in exact_hypotheses() if 3 not in (h.source, h.target)]
    hypotheses.append(Hypothesis(3, 0, relative(3, 0), 0.1, False))
    hypotheses.append(Hypothesis(3, 2, relative(3, 2), 0.35, True))
    chosen = choose_poses(4, hypotheses)
    assert_true_pose(chosen.poses[3], 3)
    assert chosen.confirmed[3] and chosen.agreeing[3] == [0, 2]
    # one weak registration alone is not enough
    alone = [h for h in hypotheses if not (h.source == 3 and h.target == 2)]
    assert choose_poses(4, alone).poses[3] is None


def test_agreeing_cameras_and_bad_arguments():
    poses = [relative(c, 0) for c in range(4)]
    assert agreeing_cameras(4, exact_hypotheses(), poses) == [
        [1, 2, 3],
        [0, 2, 3],
        [0, 1, 3],
        [0, 1, 2],
    ]
    with pytest.raises(ValueError, match="reference"):
        choose_poses(4, [], reference=4)
    with pytest.raises(ValueError, match="positive"):
        choose_poses(4, [], rotation_tolerance=0)
    lonely = choose_poses(3, [])
    assert lonely.poses[1:] == [None, None] and lonely.confirmed == [True, False, False]


# --- through build_map: the flipped pair ranks first, greedy takes it, the cycles do not ------


def test_build_map_cycles_reject_a_flipped_pair_that_greedy_merges():
    rng = np.random.default_rng(0)
    world = rng.uniform([-1, -1, -1], [1, 1, 1], size=(600, 3))
    ids = np.arange(len(world)) / len(world)
    clouds = []
    for pose in TRUTH:
        own = (world - pose[:3, 3]) @ pose[:3, :3]  # X_c = inv(P_c) X_world
        clouds.append(np.concatenate([own, ids[:, None], np.full((len(world), 2), 0.5)], axis=1))

    def register_fn(source, target, seed):
        del seed
        s = next(c for c in range(4) if np.array_equal(source, clouds[c]))
        t = next(c for c in range(4) if np.array_equal(target, clouds[c]))
        truth = np.linalg.inv(TRUTH[t]) @ TRUTH[s]
        if {s, t} == {0, 1}:  # the flip: the highest fitness of every pair
            return SimpleNamespace(
                transform=FLIP @ truth if s == 1 else truth @ np.linalg.inv(FLIP),
                fitness=0.95,
                inlier_rmse=0.0,
                success=True,
            )
        return SimpleNamespace(transform=truth, fitness=0.5, inlier_rmse=0.0, success=True)

    clouds = [c.astype(np.float32) for c in clouds]
    common = dict(
        maps=[(c, np.zeros((0, 2), np.int32)) for c in clouds],
        voxel_size=0.0,
        register_fn=register_fn,
        icp=False,
        workers=1,
        score="fitness",
    )
    greedy = build_map(clouds, refine="greedy", **common)
    assert not np.allclose(greedy.poses[1], relative(1, 0), atol=1e-3)  # greedy merged the flip
    joint = build_map(clouds, refine="joint", **common)
    for c in range(4):
        np.testing.assert_allclose(joint.cycle_poses[c], relative(c, 0), atol=1e-5)
    assert [row["cycle_confirmed"] for row in joint.cameras] == [True] * 4


def test_lower_ranked_hypotheses_enter_the_cycle_check():
    """With ``pair_hypotheses=2`` the registration's second hypothesis (here the true pose
    behind a flip) is kept in the table and offered to the cycle check."""
    world = np.random.default_rng(1).uniform(-1, 1, size=(300, 3))
    clouds = []
    for pose in TRUTH[:3]:
        own = (world - pose[:3, 3]) @ pose[:3, :3]
        clouds.append(np.concatenate([own, np.full((len(world), 3), 0.5)], axis=1))
    clouds = [c.astype(np.float32) for c in clouds]

    class Register:
        def camera(self, points):
            return next(c for c in range(3) if np.array_equal(points, clouds[c]))

        def __call__(self, source, target, seed):
            return self.hypotheses(source, target, seed, 1)[0]

        def hypotheses(self, source, target, seed, k):
            s, t = self.camera(source), self.camera(target)
            truth = relative(s, t)
            true = SimpleNamespace(transform=truth, fitness=0.4, inlier_rmse=0.0, success=True)
            if {s, t} != {0, 1}:
                return [true][:k]
            flip = FLIP @ truth if s == 1 else truth @ np.linalg.inv(FLIP)
            wrong = SimpleNamespace(transform=flip, fitness=0.9, inlier_rmse=0.0, success=True)
            return [wrong, true][:k]

    common = dict(
        maps=[(c, np.zeros((0, 2), np.int32)) for c in clouds],
        voxel_size=0.0,
        register_fn=Register(),
        icp=False,
        workers=1,
        refine="cycles",
    )
    result = build_map(clouds, pair_hypotheses=2, **common)
    rows = {(r["source"][0], r["target"][0]): r for r in result.pairs if r["round"] == 1}
    assert len(rows[(1, 0)]["alternatives"]) == 1 and rows[(1, 2)]["alternatives"] == []
    for c in range(3):
        np.testing.assert_allclose(result.cycle_poses[c], relative(c, 0), atol=1e-6)
    assert 0 in result.cameras[1]["agreeing"]  # the lower-ranked hypothesis of (1, 0) agrees
    single = build_map(clouds, pair_hypotheses=1, **common)
    assert all(r["alternatives"] == [] for r in single.pairs)
    assert 0 not in single.cameras[1]["agreeing"]  # only the flip was kept for (1, 0)
