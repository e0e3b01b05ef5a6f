"""build_map: the greedy bookkeeping (oracle registration), the pose graph, the synthetic room."""

import dataclasses
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from jaxgng.calibration.build import build_map
from jaxgng.calibration.pairs import color_fitness, pair_seed
from jaxgng.calibration.posegraph import optimise_pose_graph
from tests.helpers import moved, oracle_register, random_pose, strip_cameras

# The synthetic-room tests fit the 4-camera demo scene, as the CLI's calibrate test does: one
# xdist worker runs them all, so the fit compiles once per run (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("demo_scene_4")


def pose_error(pose, truth):
    delta = np.linalg.inv(truth) @ pose
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
    return angle, np.linalg.norm(pose[:3, 3] - truth[:3, 3])


def build_oracle(clouds, register_fn=oracle_register, **options):
    options.setdefault("refine", "greedy")  # the bookkeeping of Fig. 11, unrefined
    options.setdefault("reference", 0)  # in camera 0's frame, as Fig. 11 merges
    return build_map(
        clouds,
        maps=[(c, np.zeros((0, 2), np.int32)) for c in clouds],
        voxel_size=0.0,
        register_fn=register_fn,
        icp=False,
        **options,
    )


@pytest.mark.parametrize("order", [[0, 1, 2, 3, 4], [4, 2, 0, 3, 1], [3, 4, 1, 2, 0]])
def test_greedy_connects_overlapping_cameras_and_reports_the_lonely_one(order):
    clouds, truths = strip_cameras(0, order)
    result = build_oracle(clouds)
    lonely = order.index(4)
    for c, pose in enumerate(result.poses):
        if c == lonely or lonely == 0:
            continue
        angle, shift = pose_error(pose, np.linalg.inv(truths[0]) @ truths[c])
        assert angle < 1e-4 and shift < 1e-4, (c, angle, shift)
    if lonely == 0:  # camera 0 itself overlaps nobody: nothing can be placed in its frame
        assert result.connected == [True, False, False, False, False]
        assert sorted(map(sorted, result.groups[1:])) == [sorted(set(range(5)) - {0})]
    else:
        assert result.poses[lonely] is None
        assert result.connected == [c != lonely for c in range(5)]
        assert [lonely] in result.groups
        others = sorted(set(range(5)) - {lonely})
        np.testing.assert_array_equal(np.unique(result.node_camera), others)


def test_greedy_rounds_follow_fig11_bookkeeping():
    clouds, _ = strip_cameras(1, [0, 1, 2, 3, 4])
    result = build_oracle(clouds)
    # independent reference of round 1: each camera's best accepted match by shared points
    n = len(clouds)
    best = {}
    for g in range(n):
        scores = {h: oracle_register(clouds[g], clouds[h], 0) for h in range(n) if h != g}
        ok = {h: r.fitness for h, r in scores.items() if r.success}
        if ok:
            best[g] = max(ok, key=ok.get)
    want = {frozenset((g, h)) for g, h in best.items()}  # mutual picks are one merge
    got = {frozenset(m["source"] + m["target"]) for m in result.merges[0]}
    assert got == want
    assert len(result.merges[0]) == len(want)
    round1 = [row for row in result.pairs if row["round"] == 1]
    assert len(round1) == n * (n - 1)  # every map against every other, both directions
    # later rounds never re-register two groups that did not change
    seen = [(tuple(r["source"]), tuple(r["target"])) for r in result.pairs]
    assert len(seen) == len(set(seen))
    assert len(result.merges) <= n - 1
    assert result.groups[0] == [0, 1, 2, 3] and result.groups[1:] == [[4]]
    assert not any(row["accepted"] for row in result.pairs if 4 in row["source"] + row["target"])


def test_colour_fitness_counts_only_matching_colours():
    rng = np.random.default_rng(0)
    points = np.concatenate([rng.uniform(size=(500, 3)), rng.uniform(size=(500, 3))], 1)
    same = color_fitness(points, points, np.eye(4), 1e-6)
    assert same == (1.0, 1.0)
    recoloured = points.copy()
    recoloured[:250, 3:] = 1 - recoloured[:250, 3:]
    fitness, agreement = color_fitness(points, recoloured, np.eye(4), 1e-6)
    far = np.linalg.norm(points[:250, 3:] - recoloured[:250, 3:], axis=1) >= 0.1
    assert fitness == pytest.approx(1 - far.sum() / 500)
    assert agreement == pytest.approx(fitness)


def test_pose_graph_spreads_a_loop_error_and_keeps_the_reference():
    rng = np.random.default_rng(3)
    truths = [np.eye(4)] + [random_pose(rng, 1.0) for _ in range(3)]
    points = [rng.uniform(-1, 1, size=(400, 3)) for _ in truths]
    edges = []
    for s, t in [(1, 0), (2, 1), (3, 2), (0, 3), (2, 0)]:
        relative = np.linalg.inv(truths[t]) @ truths[s]
        edges.append((s, t, relative, True, points[s], moved(points[s], relative)))
    noisy = [truths[0]] + [truths[c] @ random_pose(rng, 0.02) for c in range(1, 4)]
    noisy = [noisy[0]] + [
        p if pose_error(p, t)[0] < 5 else t for p, t in zip(noisy[1:], truths[1:])
    ]
    optimised = optimise_pose_graph(noisy + [None], edges, reference=0)
    assert optimised[-1] is None
    np.testing.assert_allclose(optimised[0], np.eye(4), atol=1e-12)
    for c in range(1, 4):
        angle, shift = pose_error(optimised[c], truths[c])
        assert angle < 0.05 and shift < 1e-3, (c, angle, shift)


def test_pose_graph_constraints_are_the_merges_and_other_registrations_both_ways(monkeypatch):
    import jaxgng.calibration.build as multiview

    seen = {}
    real = multiview.optimise_pose_graph

    def spy(poses, edges, **options):
        seen["edges"] = edges
        return real(poses, edges, **options)

    monkeypatch.setattr(multiview, "optimise_pose_graph", spy)
    clouds, _ = strip_cameras(2, [0, 1, 2, 3, 4])
    result = build_oracle(clouds, refine="posegraph")
    untrusted = {(s, t): np.asarray(T) for s, t, T, trusted, _, _ in seen["edges"] if not trusted}
    merged = {
        frozenset(m["source"] + m["target"])
        for made in result.merges
        for m in made
        if len(m["source"]) == len(m["target"]) == 1
    }
    want = {
        (row["source"][0], row["target"][0]): np.asarray(row["transform"])
        for row in result.pairs
        if row["accepted"]
        and len(row["source"]) == len(row["target"]) == 1
        and frozenset(row["source"] + row["target"]) not in merged  # the merge stands for it
    }
    assert set(untrusted) == set(want) and len(want) >= 2
    assert any((t, s) in want for s, t in want)  # both directions of a pair, not the better one
    for pair, transform in want.items():  # the registrations as they came, not re-refined
        np.testing.assert_array_equal(untrusted[pair], transform)
    trusted = [edge for edge in seen["edges"] if edge[3]]
    assert len(trusted) == sum(len(made) for made in result.merges)
    for s, t, _, _, source_nodes, target_nodes in seen["edges"]:  # information from the maps
        np.testing.assert_array_equal(source_nodes, result.maps[s][0])
        np.testing.assert_array_equal(target_nodes, result.maps[t][0])


def test_pose_graph_averages_noisy_registrations_better_than_greedy():
    """Each registration is off by its own small error (seeded by the pair): the pose graph,
    which weighs every accepted registration, lands closer to the truth than greedy."""

    def noisy_register(source, target, seed):
        # about 1 degree and 2 cm off, turned about the overlap's centre as a registration
        # error is; each direction of a pair gets its own error (its own seed)
        result = oracle_register(source, target, seed)
        rng = np.random.default_rng(seed)
        axis = rng.normal(size=3)
        rotvec = np.radians(1.0) * axis / np.linalg.norm(axis)
        k = np.array(
            [[0, -rotvec[2], rotvec[1]], [rotvec[2], 0, -rotvec[0]], [-rotvec[1], rotvec[0], 0]]
        )
        angle = np.linalg.norm(rotvec)
        rotation = np.eye(3) + np.sin(angle) / angle * k + (1 - np.cos(angle)) / angle**2 * k @ k
        centre = moved(source, result.transform)[:, :3].mean(axis=0)
        error = np.eye(4)
        error[:3, :3] = rotation
        error[:3, 3] = centre - rotation @ centre + rng.uniform(-0.02, 0.02, 3)
        result.transform = error @ result.transform
        return result

    clouds, truths = strip_cameras(3, [0, 1, 2, 3, 4])
    result = build_oracle(clouds, register_fn=noisy_register, refine="posegraph")

    def mean_error(poses):  # ADD: the mean distance of each camera's points, truth to estimate
        errors = []
        for c in range(1, 4):
            truth = np.linalg.inv(truths[0]) @ truths[c]
            errors.append(
                np.linalg.norm(moved(clouds[c], poses[c]) - moved(clouds[c], truth), axis=1).mean()
            )
        return float(np.mean(errors))

    assert result.connected == [True, True, True, True, False]
    assert mean_error(result.poses) < 0.8 * mean_error(result.greedy_poses)


@pytest.mark.parametrize(
    "clouds, kwargs, error, match",
    [
        ([], {}, ValueError, "empty"),
        (np.zeros((2, 100, 3), np.float32), {}, TypeError, "list"),
        ([np.zeros((100, 4), np.float32)], {}, ValueError, r"\[D, 3\]"),
        ([np.zeros((100, 3), np.float32), np.zeros((100, 6), np.float32)], {}, ValueError, "all"),
        ([np.zeros((100, 3), np.float32)], {"refine": "best"}, ValueError, "refine"),
        ([np.zeros((100, 3), np.float32)], {"method": "icp"}, ValueError, "method"),
        ([np.zeros((100, 3), np.float32)], {"seed": 1.5}, TypeError, "seed"),
        ([np.zeros((100, 3), np.float32)], {"maps": []}, ValueError, "maps"),
        ([np.zeros((100, 3), np.float32)], {"reference": "biggest"}, ValueError, "largest"),
        ([np.zeros((100, 3), np.float32)], {"reference": 1}, ValueError, r"0\.\.0"),
        ([np.zeros((100, 3), np.float32)], {"reference": True}, TypeError, "index"),
        ([np.zeros((100, 3), np.float32)], {"workers": 0}, ValueError, "workers"),
        ([np.zeros((100, 3), np.float32)], {"workers": 1.5}, TypeError, "workers"),
        ([np.zeros((100, 3), np.float32)], {"pool": "fork"}, ValueError, "pool"),
        ([np.zeros((100, 3), np.float32)], {"refnie": "greedy"}, TypeError, "MapOptions fields"),
        ([np.zeros((100, 3), np.float32)], {"score": "best"}, ValueError, "score"),
        ([np.zeros((100, 3), np.float32)], {"options": "paper"}, TypeError, "MapOptions"),
        ([np.zeros((100, 3), np.float32)], {"fine_voxel": -1.0}, ValueError, "fine_voxel"),
        ([np.zeros((100, 3), np.float32)], {"cycle_rotation": 0}, ValueError, "cycle_rotation"),
        ([np.zeros((100, 3), np.float32)], {"cycle_near_miss": -1}, ValueError, "cycle_near_miss"),
        (
            [np.zeros((100, 3), np.float32)],
            {"cycle_near_miss": float("nan")},
            ValueError,
            "cycle_near_miss",
        ),
        ([np.zeros((100, 3), np.float32)], {"joint": {"iterations": 2}}, TypeError, "JointConfig"),
        (
            [np.zeros((100, 3), np.float32)],
            {"pool": "process", "workers": 2, "register_fn": lambda s, t, seed: None},
            TypeError,
            "module-level",
        ),
    ],
)
def test_build_map_rejects_bad_input(clouds, kwargs, error, match):
    with pytest.raises(error, match=match):
        build_map(clouds, **kwargs)


def test_map_options_presets_and_overrides():
    from jaxgng.calibration.build import MapOptions

    assert MapOptions().refine == "verified" and MapOptions().reference == "largest"
    assert MapOptions.paper().refine == "greedy" and MapOptions.paper().method == "ransac"
    assert MapOptions.posegraph().refine == "posegraph"
    assert MapOptions.fgr_baseline().method == "fgr"
    voxel = MapOptions.voxel_baseline(0.05)
    assert voxel.representation == "voxel" and voxel.voxel_size == 0.05
    assert MapOptions.paper(reference="largest").reference == "largest"
    with pytest.raises(dataclasses.FrozenInstanceError):
        MapOptions().refine = "greedy"
    assert hash(MapOptions()) == hash(MapOptions())  # frozen and hashable, like GNGConfig


# --- the synthetic room: real fits, real registration ----------------------------------------


@pytest.fixture(scope="module")
def room():
    from jaxgng.scenes.synthetic import demo_scene

    scene = demo_scene(n_cameras=4, seed=0)
    result = build_map(scene["clouds"], seed=0, refine="posegraph", workers=2)  # 2 threads
    return scene, result


def test_synthetic_room_every_camera_within_2_deg_3_cm(room):
    scene, result = room
    assert all(result.connected)
    truths = scene["poses"]
    for poses in (result.poses, result.greedy_poses):
        for c, pose in enumerate(poses):
            angle, shift = pose_error(pose, np.linalg.inv(truths[0]) @ truths[c])
            assert angle < 2.0 and shift < 0.03, (c, angle, shift)
    assert result.merged_cloud.shape[1] == 6 and len(result.merged_cloud) > 1000
    assert result.merged_edges.max() < len(result.merged_nodes)
    assert {"fit", "register", "posegraph", "total"} <= set(result.seconds)


def test_a_view_without_overlap_is_reported_unconnected(room):
    scene, result = room
    rng = np.random.default_rng(7)
    # a coloured ball seen from outside: nothing like the room
    direction = rng.normal(size=(1500, 3))
    ball = 0.4 * direction / np.linalg.norm(direction, axis=1, keepdims=True) + [0, 0, 1.5]
    ball = np.concatenate([ball, rng.uniform(size=(1500, 3))], axis=1).astype(np.float32)
    clouds = [*scene["clouds"], ball]
    maps = [*result.maps, (ball, np.zeros((0, 2), np.int32))]
    with_ball = build_map(clouds, seed=0, maps=maps)
    assert with_ball.connected == [True, True, True, True, False]
    assert with_ball.poses[4] is None
    # what the poses can be trusted for: the room's cameras overlap, fit and close cycles
    ball_row = with_ball.cameras[4]
    assert not ball_row["placed"] and ball_row["overlap"] is None
    assert not ball_row["cycle_confirmed"]
    for row in with_ball.cameras[:4]:
        assert row["placed"] and row["cycle_confirmed"], row
        assert 0.1 < row["overlap"] <= 1.0 and row["residual_m"] < 0.01, row


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_room_poses_do_not_depend_on_workers_or_pool(room):
    scene, threads = room
    joint = []
    for options in ({"workers": 1}, {"workers": 2, "pool": "process"}):
        result = build_map(scene["clouds"], seed=0, maps=threads.maps, **options)
        cost = result.registration
        assert cost["workers"] == options["workers"]
        assert (cost["start_seconds"] > 0) == (options.get("pool") == "process")
        assert cost["start_seconds"] < cost["wall_seconds"] == result.seconds["register"]
        for a, b in zip(result.greedy_poses, threads.greedy_poses):
            np.testing.assert_array_equal(a, b)
        assert [row["transform"] for row in result.pairs] == [
            row["transform"] for row in threads.pairs
        ]
        joint.append(result.poses)  # the default strategy's poses, from those registrations
    for a, b in zip(*joint):
        np.testing.assert_array_equal(a, b)
    assert threads.registration["pairs"] == len(threads.pairs) >= 12


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
@pytest.mark.parametrize("method", ["fgr", "open3d_ransac"])
def test_room_open3d_methods_do_not_depend_on_threads(room, method):
    # Open3D's random generator is one per process: two threads seeding and drawing from it at
    # once made these methods' results depend on timing (2-6 of 12 pairs differed per run)
    scene, result = room
    one = build_map(scene["clouds"], seed=0, maps=result.maps, method=method, workers=1)
    for _ in range(2):
        two = build_map(scene["clouds"], seed=0, maps=result.maps, method=method, workers=2)
        assert [row["transform"] for row in two.pairs] == [row["transform"] for row in one.pairs]


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_room_pose_graph_is_bit_identical_run_to_run(room):
    scene, result = room
    runs = [
        build_map(scene["clouds"], seed=0, maps=result.maps, refine="posegraph", workers=1)
        for _ in range(3)
    ]
    for run in runs:
        for a, b in zip(run.poses, result.poses):
            np.testing.assert_array_equal(a, b)


def test_room_reference_largest_with_an_isolated_camera_0(room):
    scene, result = room
    rng = np.random.default_rng(8)
    direction = rng.normal(size=(1500, 3))
    ball = 0.4 * direction / np.linalg.norm(direction, axis=1, keepdims=True) + [0, 0, 1.5]
    ball = np.concatenate([ball, rng.uniform(size=(1500, 3))], axis=1).astype(np.float32)
    maps = [(ball, np.zeros((0, 2), np.int32)), *result.maps]
    largest = build_map(
        [ball, *scene["clouds"]], seed=0, maps=maps, reference="largest", refine="posegraph"
    )
    assert largest.reference == 1 and largest.connected == [False, True, True, True, True]
    truths = scene["poses"]  # camera c + 1 of this run is camera c of the scene
    for poses in (largest.poses, largest.greedy_poses):  # the pose graph keeps camera 1 fixed
        assert poses[0] is None
        np.testing.assert_allclose(poses[1], np.eye(4), atol=1e-12)
        for c, pose in enumerate(poses[1:]):
            angle, shift = pose_error(pose, np.linalg.inv(truths[0]) @ truths[c])
            assert angle < 2.0 and shift < 0.03, (c, angle, shift)


# --- concurrency: results independent of workers and completion order; reference camera ------


def test_pair_seed_is_the_documented_rule_of_the_pair_alone():
    want = int(np.random.SeedSequence([7, 2, 1, 3, 1, 0]).generate_state(1, np.uint32)[0]) >> 1
    assert pair_seed(7, [3, 1], {0}) == want == pair_seed(7, (1, 3), [0])
    assert pair_seed(7, [0], [1, 3]) != want  # the other direction
    assert pair_seed(8, [1, 3], [0]) != want
    assert 0 <= pair_seed(-1, [0], [1]) < 2**31


def seeded_oracle(source, target, seed):
    """The oracle, nudged by the seed (so a changed seed changes the pose), finishing in a random
    order (a per-thread random sleep)."""
    time.sleep(
        np.random.default_rng(threading.get_ident() + time.perf_counter_ns()).uniform(0, 0.01)
    )
    result = oracle_register(source, target, seed)
    nudge = np.eye(4)
    nudge[:3, 3] = 1e-9 * (seed % 1000)
    return SimpleNamespace(**{**vars(result), "transform": nudge @ result.transform})


def test_pairs_run_concurrently_give_the_sequential_result():
    clouds, _ = strip_cameras(2, [0, 1, 2, 3, 4])
    one = build_oracle(clouds, seeded_oracle, workers=1)
    four = build_oracle(clouds, seeded_oracle, workers=4)
    assert one.registration["workers"] == 1 and four.registration["workers"] == 4
    for a, b in zip(one.poses, four.poses):
        assert (a is None and b is None) or np.array_equal(a, b)
    strip = lambda table: [{k: v for k, v in row.items() if k != "seconds"} for row in table]  # noqa: E731
    assert strip(one.pairs) == strip(four.pairs)
    for row in four.pairs:
        assert row["seed"] == pair_seed(0, row["source"], row["target"])
    cost = four.registration
    assert cost["pairs"] == len(four.pairs) == sum(cost["rounds"])
    assert cost["rounds"][0] == 5 * 4
    assert cost["pair_seconds"] == pytest.approx(sum(row["seconds"] for row in four.pairs))
    assert cost["wall_seconds"] == four.seconds["register"] > 0
    assert four.summary()["registration"] == cost


def test_reference_largest_places_the_others_when_camera_0_is_isolated():
    clouds, truths = strip_cameras(0, [4, 0, 1, 2, 3])  # camera 0 overlaps nobody
    default = build_oracle(clouds)
    assert default.reference == 0 and default.connected == [True, False, False, False, False]
    for reference, want in (("largest", 1), (2, 2)):
        result = build_oracle(clouds, reference=reference)
        assert result.reference == want and result.summary()["reference"] == want
        assert result.connected == [False, True, True, True, True]
        assert result.poses[0] is None and result.groups[0] == [1, 2, 3, 4]
        np.testing.assert_array_equal(result.poses[want], np.eye(4))
        for c in range(1, 5):
            angle, shift = pose_error(result.poses[c], np.linalg.inv(truths[want]) @ truths[c])
            assert angle < 1e-4 and shift < 1e-4, (reference, c, angle, shift)


def test_clouds_in_millimetres_are_named_with_the_conversion():
    from jaxgng.scenes.synthetic import room_cloud

    clouds = [room_cloud(3000, seed=c) for c in range(2)]
    for cloud in clouds:
        cloud[:, :3] *= 1000.0
    with pytest.warns(UserWarning, match=r"clouds\[0\] spans .* in mm.*to_metres\(cloud, 'mm'\)"):
        build_map(clouds, seed=0, representation="voxel", refine="greedy")


def test_clouds_in_metres_give_no_unit_warning():
    import warnings

    from jaxgng.calibration.build import _warn_if_not_metres
    from jaxgng.scenes.synthetic import room_cloud

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _warn_if_not_metres(room_cloud(3000, seed=0), 0)
