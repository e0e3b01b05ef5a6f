"""The plane-kept pose searches of jaxgng.registration.global_stage against known poses."""

import numpy as np
import pytest

from jaxgng.registration.global_stage import (
    dominant_normal,
    ground_height,
    plane_sweep,
    rotation_about,
    rotation_between,
)


def turn(degrees, shift):
    """f64[4, 4]: a turn about z by ``degrees`` and a shift."""
    pose = np.eye(4)
    pose[:3, :3] = rotation_about(np.array([0.0, 0.0, 1.0]), [np.radians(degrees)])[0]
    pose[:3, 3] = shift
    return pose


def moved(xyz, pose):
    return xyz @ pose[:3, :3].T + pose[:3, 3]


def errors(a, b):
    delta = np.linalg.inv(b) @ a
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
    return angle, np.linalg.norm(delta[:3, 3])


def l_shaped_room(rng, n=6000):
    """Points of a floor, two walls of different lengths and two boxes: no symmetry."""
    floor = np.column_stack([rng.uniform(0, 4, n), rng.uniform(0, 3, n), np.zeros(n)])
    wall_a = np.column_stack(
        [rng.uniform(0, 4, n // 2), np.full(n // 2, 3.0), rng.uniform(0, 2, n // 2)]
    )
    wall_b = np.column_stack(
        [np.zeros(n // 3), rng.uniform(0, 3, n // 3), rng.uniform(0, 2, n // 3)]
    )
    box_a = rng.uniform([2.5, 0.5, 0.0], [3.2, 1.1, 0.8], size=(n // 4, 3))
    box_b = rng.uniform([0.4, 1.8, 0.0], [0.9, 2.6, 1.4], size=(n // 4, 3))
    return np.concatenate([floor, wall_a, wall_b, box_a, box_b])


def test_plane_sweep_finds_the_turn_without_any_correspondence():
    rng = np.random.default_rng(2)
    room = l_shaped_room(rng)
    truth = turn(131.0, [1.3, -0.8, 0.0])
    target = moved(room, truth)
    source = room[rng.permutation(len(room))[: len(room) // 2]]  # another sampling of it
    transforms, scores = plane_sweep(
        source, target, tilt=np.eye(3), normal=[0, 0, 1], lift=0.0, k=4, cell=0.08, step_deg=5.0
    )
    angle, shift = errors(transforms[0], truth)
    # the steps are 5 deg and 8 cm; the peak interpolated between them is a tenth of that off
    assert angle < 1.0 and shift < 0.04, (angle, shift)
    assert np.all(np.diff(scores) <= 0)
    for degrees in np.degrees(
        [
            np.arctan2(t[1, 0], t[0, 0]) - np.arctan2(transforms[0][1, 0], transforms[0][0, 0])
            for t in transforms[1:]
        ]
    ):
        assert abs((degrees + 180) % 360 - 180) > 15.0  # the modes are distinct turns


def test_plane_helpers():
    rng = np.random.default_rng(3)
    up = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    normals = np.concatenate([np.tile(up, (300, 1)), -np.tile(up, (100, 1))])
    normals += 0.02 * rng.normal(size=normals.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.concatenate([normals, rng.normal(size=(150, 3))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    found, fraction = dominant_normal(normals)
    assert abs(found @ up) > 0.999 and 0.7 < fraction < 0.75
    rotation = rotation_between(up, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(rotation @ up, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    opposite = rotation_between([0, 0, 1.0], [0, 0, -1.0])
    np.testing.assert_allclose(opposite @ [0, 0, 1.0], [0, 0, -1], atol=1e-12)
    floor = np.column_stack([rng.uniform(size=(500, 2)), np.full(500, 0.7)])
    clutter = rng.uniform([0, 0, 0.8], [1, 1, 2.0], size=(200, 3))
    assert ground_height(np.concatenate([floor, clutter]), [0, 0, 1]) == pytest.approx(
        0.7, abs=0.01
    )


def test_bad_plane_search_input():
    with pytest.raises(ValueError, match="normals must be"):
        dominant_normal(np.zeros((0, 3)))


def test_a_method_added_to_the_table_is_what_register_runs(monkeypatch):
    """A new global method is one row of GLOBAL_METHODS: register, RegistrationConfig and
    MapOptions take its name; register_hypotheses refuses a method that keeps one pose."""
    from jaxgng import MapOptions, register, register_hypotheses
    from jaxgng.registration import GLOBAL_METHODS, GlobalMethod, RegistrationConfig

    calls = []
    shift = turn(0.0, [0.05, -0.03, 0.02])

    def known_shift(pair, distance, seed, config):
        calls.append((pair.source.shape, pair.pairs.shape[1], distance > 0, seed, config.method))
        return shift, 0, 0  # the true pose: the refinement keeps it

    rng = np.random.default_rng(3)
    xyz = l_shaped_room(rng, 1200)
    source = np.c_[xyz, rng.uniform(0, 1, (len(xyz), 3))].astype(np.float32)
    target = source.copy()
    target[:, :3] = moved(source[:, :3], shift)
    with pytest.raises(ValueError, match="method must be one of"):
        RegistrationConfig(method="known_shift")
    monkeypatch.setitem(GLOBAL_METHODS, "known_shift", GlobalMethod(known_shift, False, "test"))
    assert RegistrationConfig(method="known_shift").method == "known_shift"
    assert MapOptions(method="known_shift").method == "known_shift"
    result = register(source, target, seed=7, method="known_shift")
    assert calls == [((len(xyz), 6), 2, True, 7, "known_shift")]
    assert result.method == "known_shift" and result.success
    rotation, translation = errors(result.transform, shift)
    assert rotation < 0.5 and translation < 0.01
    with pytest.raises(ValueError, match='needs method="ransac"'):
        register_hypotheses(source, target, method="known_shift")
