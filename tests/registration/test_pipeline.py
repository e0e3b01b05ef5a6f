"""Registration on topological maps (section 4.1) against known transforms and real ground truth."""

from pathlib import Path

import numpy as np
import pytest

from jaxgng import registration as reg
from jaxgng.io import read_cloud
from jaxgng.registration import RegistrationResult, estimate_normals_and_features, register
from jaxgng.scenes.synthetic import room_cloud
from tests.helpers import ROOM_CENTRE, fit_map, pose_errors, rigid


def read_gt(path, source, target):
    rows = [line.split() for line in Path(path).read_text().splitlines() if line.strip()]
    for i in range(0, len(rows), 5):
        if (int(rows[i][0]), int(rows[i][1])) == (source, target):
            return np.array([[float(v) for v in row] for row in rows[i + 1 : i + 5]])
    raise KeyError((source, target))


# Every map of this file is fitted to a cloud of FIT_POINTS points with the default config
# (room_maps, in tests/conftest.py, and kitchen), so the whole file compiles the fit once; the
# group keeps the file (and the other tests that fit FIT_POINTS points with the default config)
# on one xdist worker, so it compiles once per run.
pytestmark = pytest.mark.xdist_group("default_fit_50k")


@pytest.fixture(scope="module")
def kitchen(data_dir):
    """GNG maps (2000 nodes) of the 0.01 m voxel clouds of 7-Scenes frames 300 and 999, and GT."""
    maps = {}
    for frame in (300, 999):
        cloud = read_cloud(data_dir / "clouds" / "7scenes_redkitchen" / f"frame-{frame:06d}.ply")
        voxel = reg.voxel_downsample(cloud, 0.01)  # 50,247 and 56,716 points
        maps[frame] = fit_map(voxel, seed=0)
    truth = read_gt(data_dir / "7scenes_redkitchen" / "pairs_gt.log", 300, 999)
    return maps, truth


def test_synthetic_pair_recovered_within_1deg_1cm(room_maps):
    source, target_unmoved = room_maps
    truth = rigid(130.0, [0.3, -1.0, 0.5], [0.6, -0.4, 0.5])  # any rotation, well over 90 deg
    target = reg.transform_points(target_unmoved, truth).astype(np.float32)
    result = register(
        source,
        target,
        seed=0,
        source_viewpoint=ROOM_CENTRE,
        target_viewpoint=reg.transform_points(ROOM_CENTRE[None], truth)[0],
    )
    assert isinstance(result, RegistrationResult)
    assert result.transform.shape == (4, 4) and result.transform.dtype == np.float64
    rotation_error, translation_error = pose_errors(result.transform, truth)
    assert rotation_error < 1.0 and translation_error < 0.01, (rotation_error, translation_error)
    assert result.success and result.fitness > 0.9
    assert set(result.seconds) >= {"features", "global", "refine", "verify", "total"}
    assert result.correspondences == round(result.fitness * len(source))


def test_real_pair_300_to_999_within_5deg_5cm(kitchen):
    maps, truth = kitchen
    move = rigid(75.0, [1.0, 2.0, -0.5], [0.3, 0.8, -0.2])  # the source starts far from the target
    moved = reg.transform_points(maps[300], move).astype(np.float32)
    result = register(moved, maps[999], seed=0, source_viewpoint=move[:3, 3])
    # the estimate composed with the initial move, in the source camera's frame
    rotation_error, translation_error = pose_errors(result.transform @ move, truth)
    assert rotation_error < 5.0 and translation_error < 0.05, (rotation_error, translation_error)
    assert result.success


def test_fgr_and_open3d_ransac_recover_the_real_pair(kitchen):
    maps, truth = kitchen
    for method in ("fgr", "open3d_ransac"):
        result = register(maps[300], maps[999], seed=1, method=method)
        rotation_error, translation_error = pose_errors(result.transform, truth)
        assert rotation_error < 5.0 and translation_error < 0.05, (method, rotation_error)
        assert result.method == method


def test_non_overlapping_pairs_are_not_successes(kitchen, room_maps):
    maps, _ = kitchen
    nodes = maps[999]
    x = nodes[:, 0]
    low, high = np.quantile(x, [0.4, 0.6])
    halves = register(nodes[x < low], nodes[x > high], seed=0)  # disjoint by construction
    other_scene = register(maps[300], room_maps[0], seed=0, target_viewpoint=ROOM_CENTRE)
    for result in (halves, other_scene):
        assert not result.success, (result.fitness, result.support)
        assert np.all(np.isfinite(result.transform))


def test_same_seed_same_transform(kitchen):
    maps, _ = kitchen
    for method in ("ransac", "open3d_ransac", "fgr"):
        first = register(maps[300], maps[999], seed=3, method=method)
        second = register(maps[300], maps[999], seed=3, method=method)
        np.testing.assert_array_equal(first.transform, second.transform, err_msg=method)
        assert first.fitness == second.fitness and first.support == second.support


def test_ransac_recovers_a_known_transform_among_outliers():
    rng = np.random.default_rng(0)
    source = rng.uniform(-1, 1, (400, 3))
    truth = rigid(40.0, [1.0, 1.0, 0.0], [0.2, -0.1, 0.3])
    target = reg.transform_points(source, truth)[:, :3]
    pairs = np.stack([np.arange(400), np.arange(400)], axis=1)
    wrong = rng.random(400) < 0.8  # 80 % of the correspondences point at a random target
    pairs[wrong, 1] = rng.integers(0, 400, int(wrong.sum()))
    transform, inliers, iterations = reg.ransac_correspondences(
        source, target, pairs, distance=0.01, seed=5
    )
    np.testing.assert_allclose(transform, truth, atol=1e-9)
    assert inliers == int(np.sum(pairs[:, 1] == np.arange(400)))
    assert 0 < iterations < 100_000  # the confidence rule stopped it
    again = reg.ransac_correspondences(source, target, pairs, distance=0.01, seed=5)
    np.testing.assert_array_equal(again[0], transform)


def test_normals_face_the_viewpoint_and_features_carry_colour():
    rng = np.random.default_rng(1)
    plane = np.concatenate(
        [rng.uniform(-1, 1, (300, 2)), np.full((300, 1), 2.0), rng.uniform(0, 1, (300, 3))], axis=1
    )
    normals, features = estimate_normals_and_features(plane, color_weight=10.0)
    assert normals.shape == (300, 3) and features.shape == (300, 36)
    np.testing.assert_allclose(normals[:, 2], -1.0, atol=1e-6)  # towards the origin camera
    np.testing.assert_allclose(features[:, 33:], 10.0 * plane[:, 3:], rtol=1e-12)
    flipped, _ = estimate_normals_and_features(plane, viewpoint=[0, 0, 5])
    np.testing.assert_allclose(flipped[:, 2], 1.0, atol=1e-6)


@pytest.mark.parametrize("refinement", reg.REFINEMENTS)
def test_refine_colored_icp_pulls_a_perturbed_pose_in(room_maps, refinement):
    source, target = room_maps
    start = rigid(2.0, [0, 0, 1], [0.03, -0.02, 0.0])
    spacing = reg.node_spacing(source)
    result = reg.refine_colored_icp(
        source,
        target,
        start,
        distance=spacing,
        source_viewpoint=ROOM_CENTRE,
        target_viewpoint=ROOM_CENTRE,
        refinement=refinement,
    )
    rotation_error, translation_error = pose_errors(result.transform, np.eye(4))
    assert rotation_error < 0.5 and translation_error < 0.01, (refinement, rotation_error)
    assert result.success and result.method == "icp"
    # the start was 3.6 cm off: the refinement must have moved it
    assert pose_errors(start, np.eye(4))[1] - translation_error > 0.02


def test_remove_outliers_drops_flying_pixels_and_keeps_the_surface():
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 60), np.linspace(0, 1, 60)), -1).reshape(-1, 2)
    surface = np.concatenate([grid, np.full((len(grid), 1), 2.0)], axis=1)
    flying = rng.uniform([0, 0, 2.3], [1, 1, 3.5], (40, 3))  # isolated points behind the edge
    points = np.concatenate([surface, flying])
    cloud = np.concatenate([points, rng.uniform(0, 1, (len(points), 3))], axis=1)
    kept = reg.remove_outliers(cloud)
    assert kept.dtype == np.float32 and kept.shape[1] == 6
    kept_flying = np.sum(kept[:, 2] > 2.2)
    kept_surface = np.sum(np.abs(kept[:, 2] - 2.0) < 1e-6)
    assert kept_flying == 0, kept_flying
    assert kept_surface >= 0.95 * len(surface), kept_surface


def test_register_voxel_runs_the_voxel_pipeline():
    cloud = room_cloud(8_000, seed=3)
    truth = rigid(20.0, [0, 1, 0], [0.1, 0.0, 0.2])
    moved = reg.transform_points(cloud, truth).astype(np.float32)
    result = reg.register_voxel(
        cloud,
        moved,
        voxel_size=0.12,
        seed=0,
        source_viewpoint=ROOM_CENTRE,
        target_viewpoint=reg.transform_points(ROOM_CENTRE[None], truth)[0],
    )
    rotation_error, translation_error = pose_errors(result.transform, truth)
    assert rotation_error < 2.0 and translation_error < 0.03
    assert result.seconds["total"] >= result.seconds["downsample"] > 0


def test_refine_on_denser_clouds():
    cloud = room_cloud(8_000, seed=4)
    truth = rigid(-35.0, [1, 0, 1], [0.0, 0.2, -0.1])
    moved = reg.transform_points(cloud, truth).astype(np.float32)
    viewpoints = dict(
        source_viewpoint=ROOM_CENTRE,
        target_viewpoint=reg.transform_points(ROOM_CENTRE[None], truth)[0],
    )
    coarse = (reg.voxel_downsample(cloud, 0.15), reg.voxel_downsample(moved, 0.15))
    dense = (reg.voxel_downsample(cloud, 0.06), reg.voxel_downsample(moved, 0.06))
    result = register(*coarse, seed=0, refine_on=dense, **viewpoints)
    rotation_error, translation_error = pose_errors(result.transform, truth)
    assert rotation_error < 1.0 and translation_error < 0.02
    with pytest.raises(ValueError, match="refine_on must be a pair"):
        register(*coarse, refine_on=dense[0], **viewpoints)


@pytest.mark.parametrize(
    "source, target, error, message",
    [
        (np.zeros((2, 6)), np.zeros((10, 6)), ValueError, "at least 3"),
        (np.zeros((10, 4)), np.zeros((10, 4)), ValueError, r"\[n, 3\] \(xyz\) or \[n, 6\]"),
        (np.zeros((10, 3)), np.zeros((10, 6)), ValueError, "same width"),
        (np.full((10, 6), np.nan), np.zeros((10, 6)), ValueError, "NaN"),
        (np.zeros((10, 6)), np.zeros((10, 7)), ValueError, "same width"),
        (np.full((10, 6), 255.0), np.zeros((10, 6)), ValueError, r"255"),
        (np.zeros(6), np.zeros((10, 6)), ValueError, "2-D"),
        ("nodes", np.zeros((10, 6)), TypeError, "numeric"),
    ],
)
def test_bad_inputs_raise_clear_errors(source, target, error, message):
    with pytest.raises(error, match=message):
        register(source, target)


def test_bad_options_raise_clear_errors():
    points = np.random.default_rng(0).uniform(0, 1, (50, 6))
    with pytest.raises(ValueError, match="method must be one of"):
        register(points, points, method="icp")
    with pytest.raises(TypeError, match="seed must be an integer"):
        register(points, points, seed=1.5)
    with pytest.raises(ValueError, match="source_viewpoint"):
        register(points, points, source_viewpoint=[0, 0])
    with pytest.raises(ValueError, match="threads"):
        register(points, points, threads=0)
    with pytest.raises(ValueError, match="4x4"):
        reg.refine_colored_icp(points, points, np.eye(3), distance=0.1)
    with pytest.raises(ValueError, match="refinement must be one of"):
        register(points, points, refinement="icp")
    with pytest.raises(ValueError, match="refinement must be one of"):
        reg.refine_colored_icp(points, points, np.eye(4), distance=0.1, refinement="colour")
    with pytest.raises(ValueError, match="voxel_size"):
        reg.voxel_downsample(points, 0.0)
    from jaxgng._util.open3d import open3d

    o3d = open3d()  # an Open3D cloud is taken; without colours it pairs with xyz only
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[:, :3].astype(np.float64)))
    with pytest.raises(ValueError, match="same width"):
        register(pcd, points)


def test_degenerate_small_inputs_do_not_crash():
    points = np.random.default_rng(2).uniform(0, 1, (5, 6))
    result = register(points, points, seed=0)
    assert np.all(np.isfinite(result.transform)) and isinstance(result.success, bool)


# --- the RANSAC refit (issue 12, item 6) -----------------------------------------------------


def refit_losing_correspondences():
    """55 correspondences, all inliers of the identity, whose least-squares refit loses 5.

    Under the identity 20 pairs are exact, 30 are off by +0.5 d along x and 5 by -0.96 d, so all
    55 lie within d. A least-squares fit on them moves x by about their mean offset, +0.185 d,
    which puts the 5 at about 1.145 d: a refit that loses inliers.
    """
    rng = np.random.default_rng(0)
    distance = 0.1
    source = rng.uniform(-1, 1, (55, 3))
    offsets = np.zeros(55)
    offsets[:5], offsets[5:35] = -0.96 * distance, 0.5 * distance
    target = source.copy()
    target[:, 0] += offsets
    return source, target, np.stack([np.arange(55)] * 2, axis=1), distance


def count_within(source, target, transform, distance):
    moved = reg.transform_points(source, transform)[:, :3]
    return int(np.sum(np.linalg.norm(moved - target, axis=1) < distance))


def test_ransac_does_not_keep_a_refit_that_loses_inliers():
    source, target, pairs, distance = refit_losing_correspondences()
    # the premise, computed independently: the translation-only least-squares fit loses 5
    shifted = np.eye(4)
    shifted[:3, 3] = np.mean(target - source, axis=0)
    assert count_within(source, target, np.eye(4), distance) == 55
    assert count_within(source, target, shifted, distance) == 50
    transform, inliers, _ = reg.ransac_correspondences(
        source, target, pairs, distance=distance, seed=0
    )
    assert inliers == count_within(source, target, transform, distance) == 55
    # the refit alone, started at the identity: the lossy refit is reverted
    rotation, translation, kept = reg.refit_on_inliers(
        source, target, np.eye(3), np.zeros(3), distance**2
    )
    assert kept == 55
    np.testing.assert_array_equal(rotation, np.eye(3))
    np.testing.assert_array_equal(translation, np.zeros(3))


# --- several distinct hypotheses (for cycle consistency across cameras) -----------------------


def test_ransac_hypotheses_find_two_known_poses_in_rank_order():
    rng = np.random.default_rng(4)
    source = rng.uniform(-1, 1, (400, 3))
    first = rigid(30.0, [0, 0, 1], [0.1, 0.2, 0.0])
    second = first @ rigid(90.0, [0, 0, 1], [0.0, 0.0, 0.0])  # a 90-degree flip of the first
    target = np.concatenate([reg.transform_points(source, T)[:, :3] for T in (first, second)])
    index = np.arange(400)
    pairs = np.stack([index, index], axis=1)  # group A (240) -> first, B (120) -> second
    pairs[240:360, 1] += 400
    pairs[360:, 1] = rng.integers(0, 800, 40)  # 40 random
    transforms, inliers, _ = reg.ransac_hypotheses(
        source, target, pairs, distance=0.01, k=3, seed=1
    )
    assert 2 <= len(transforms) <= 3 and transforms.shape[1:] == (4, 4)
    np.testing.assert_allclose(transforms[0], first, atol=1e-9)
    np.testing.assert_allclose(transforms[1], second, atol=1e-9)
    matched = target[pairs[:, 1]]
    for transform, count in zip(transforms, inliers):
        assert count == count_within(source[pairs[:, 0]], matched, transform, 0.01)
    assert inliers[0] >= 240 and 120 <= inliers[1] < inliers[0]
    assert np.all(np.diff(inliers) <= 0)
    # the best hypothesis is ransac_correspondences' result, bit for bit
    best, best_inliers, _ = reg.ransac_correspondences(source, target, pairs, distance=0.01, seed=1)
    np.testing.assert_array_equal(best, transforms[0])
    assert best_inliers == inliers[0]
    # rotation-only distinctness: a 90-degree flip is distinct, a 5-degree one is not at 10
    only_one, _, _ = reg.ransac_hypotheses(
        source, target, pairs, distance=0.01, k=3, seed=1, min_angle_deg=120.0
    )
    assert len(only_one) == 1


def rotation_gap_deg(first, second):
    cos = (np.trace(first[:3, :3].T @ second[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def test_register_hypotheses_distinct_ranked_and_first_is_register(room_maps):
    source, target_unmoved = room_maps
    truth = rigid(130.0, [0.3, -1.0, 0.5], [0.6, -0.4, 0.5])
    target = reg.transform_points(target_unmoved, truth).astype(np.float32)
    views = dict(
        source_viewpoint=ROOM_CENTRE,
        target_viewpoint=reg.transform_points(ROOM_CENTRE[None], truth)[0],
    )
    results = reg.register_hypotheses(source, target, k=4, seed=2, **views)
    single = register(source, target, seed=2, **views)
    assert 1 <= len(results) <= 4 and all(isinstance(r, RegistrationResult) for r in results)
    np.testing.assert_array_equal(results[0].transform, single.transform)
    assert results[0].fitness == single.fitness and results[0].support == single.support
    assert [r.hypothesis for r in results] == sorted({r.hypothesis for r in results})
    assert results[0].hypothesis == 0
    assert all(a.global_inliers >= b.global_inliers for a, b in zip(results, results[1:]))
    centre = source[:, :3].mean(axis=0)
    cfg = reg.RegistrationConfig()
    for i, a in enumerate(results):
        for b in results[i + 1 :]:
            for first, second in (
                (a.transform, b.transform),
                (a.global_transform, b.global_transform),
            ):
                gap = np.linalg.norm(
                    reg.transform_points(centre[None], first)
                    - reg.transform_points(centre[None], second)
                )
                assert (
                    rotation_gap_deg(first, second) > cfg.distinct_angle_deg
                    or gap > cfg.distinct_shift * results[0].spacing
                )
    again = reg.register_hypotheses(source, target, k=4, seed=2, **views)
    for a, b in zip(results, again, strict=True):
        np.testing.assert_array_equal(a.transform, b.transform)
    assert len(reg.register_hypotheses(source, target, k=1, seed=2, **views)) == 1
    with pytest.raises(ValueError, match='needs method="ransac"'):
        reg.register_hypotheses(source, target, k=2, method="fgr")
    with pytest.raises(ValueError, match="k must be a positive integer"):
        reg.register_hypotheses(source, target, k=0)


# --- xyz-only (colourless) points, issue 15 item 4 -------------------------------------------


def test_xyz_only_maps_are_registered_geometrically(room_maps):
    source, target_unmoved = (nodes[:, :3] for nodes in room_maps)
    truth = rigid(130.0, [0.3, -1.0, 0.5], [0.6, -0.4, 0.5])
    target = reg.transform_points(target_unmoved, truth).astype(np.float32)
    views = dict(
        source_viewpoint=ROOM_CENTRE,
        target_viewpoint=reg.transform_points(ROOM_CENTRE[None], truth)[0],
    )
    result = register(source, target, seed=0, **views)
    rotation_error, translation_error = pose_errors(result.transform, truth)
    assert rotation_error < 1.0 and translation_error < 0.01, (rotation_error, translation_error)
    assert result.success and result.refinement == "gicp"  # the default's geometric stage
    coloured_target = reg.transform_points(room_maps[1], truth).astype(np.float32)
    coloured = register(room_maps[0], coloured_target, seed=0, **views)
    assert coloured.refinement == "gicp_colored_icp"
    # with color_weight=0 the features ignore colour: the same RANSAC pose, then other ICPs
    np.testing.assert_array_equal(result.global_transform, coloured.global_transform)
    plane = register(source, target, seed=0, refinement="point_to_plane", **views)
    assert plane.refinement == "point_to_plane"
    assert max(pose_errors(plane.transform, truth)[0], 0) < 1.0
    unrefined = register(source, target, seed=0, refine=False, **views)
    assert unrefined.refinement == "none"
    # Colored ICP cannot run without colour: refused, naming the geometric choices
    with pytest.raises(ValueError, match='needs colours.*"gicp" or "point_to_plane"'):
        register(source, target, refinement="colored_icp")
    with pytest.raises(ValueError, match="needs colours"):
        reg.refine_colored_icp(source, target, np.eye(4), distance=0.1, refinement="colored_icp")
    refined = reg.refine_colored_icp(
        source, target, rigid(2.0, [0, 0, 1], [0.02, 0, 0]) @ truth, distance=0.05, **views
    )
    assert refined.refinement == "gicp" and pose_errors(refined.transform, truth)[1] < 0.01
    _, features = estimate_normals_and_features(source)
    assert features.shape == (len(source), 33)


# --- options: RegistrationConfig and its presets ---------------------------------------------


def test_config_presets_and_old_keywords_give_the_same_registration(room_maps):
    source, target = room_maps
    cfg = reg.RegistrationConfig(refinement="gicp", icp_scales=[2.0, 1.0])
    assert cfg.icp_scales == (2.0, 1.0) and hash(cfg) == hash(
        reg.RegistrationConfig(refinement="gicp", icp_scales=(2.0, 1.0))
    )
    by_config = register(source, target, seed=1, config=cfg, target_viewpoint=ROOM_CENTRE)
    by_keywords = register(
        source,
        target,
        seed=1,
        refinement="gicp",
        icp_scales=(2.0, 1.0),
        target_viewpoint=ROOM_CENTRE,
    )
    np.testing.assert_array_equal(by_config.transform, by_keywords.transform)
    assert reg.RegistrationConfig.preset("fgr").method == "fgr"
    assert reg.RegistrationConfig.preset("paper").refinement == "colored_icp"
    assert reg.RegistrationConfig.preset("voxel").voxel_size == 0.01
    fgr = register(source, target, seed=1, config="fgr", target_viewpoint=ROOM_CENTRE)
    assert fgr.method == "fgr"
    # a keyword overrides the preset's field
    assert register(source, target, config="fgr", method="ransac", refine=False).method == "ransac"


def test_voxel_preset_is_register_voxel():
    cloud = room_cloud(8_000, seed=3)
    truth = rigid(20.0, [0, 1, 0], [0.1, 0.0, 0.2])
    moved = reg.transform_points(cloud, truth).astype(np.float32)
    views = dict(
        source_viewpoint=ROOM_CENTRE,
        target_viewpoint=reg.transform_points(ROOM_CENTRE[None], truth)[0],
    )
    preset = register(cloud, moved, seed=0, config="voxel", voxel_size=0.12, **views)
    voxel = reg.register_voxel(cloud, moved, voxel_size=0.12, seed=0, **views)
    np.testing.assert_array_equal(preset.transform, voxel.transform)
    assert "downsample" in preset.seconds


@pytest.mark.parametrize(
    "options, error, message",
    [
        (dict(method="icp"), ValueError, "method must be one of"),
        (dict(refinement="colour"), ValueError, "refinement must be one of"),
        (dict(normal_neighbours=2), ValueError, "normal_neighbours must be an integer >= 3"),
        (dict(max_iterations=0), ValueError, "max_iterations"),
        (dict(confidence=1.0), ValueError, "confidence"),
        (dict(ransac_distance=0.0), ValueError, "ransac_distance"),
        (dict(icp_scales=()), ValueError, "icp_scales"),
        (dict(icp_scales=(1.0, -2.0)), ValueError, "icp_scales"),
        (dict(lambda_geometric=1.5), ValueError, "lambda_geometric"),
        (dict(spacing=-1.0), ValueError, "spacing"),
        (dict(voxel_size=float("nan")), ValueError, "voxel_size"),
        (dict(threads=True), ValueError, "threads"),
        (dict(refine="yes"), TypeError, "refine must be True or False"),
        (dict(color_weight=-1), ValueError, "color_weight"),
        (dict(distinct_angle_deg=0), ValueError, "distinct_angle_deg"),
    ],
)
def test_bad_config_raises_clear_errors(options, error, message):
    with pytest.raises(error, match=message):
        reg.RegistrationConfig(**options)


def test_bad_config_arguments_raise_clear_errors():
    points = np.random.default_rng(0).uniform(0, 1, (50, 6))
    with pytest.raises(TypeError, match="unknown option.*RegistrationConfig"):
        register(points, points, icp_iterationz=3)
    with pytest.raises(ValueError, match="unknown registration preset"):
        register(points, points, config="fast")
    with pytest.raises(TypeError, match="config must be a RegistrationConfig"):
        register(points, points, config={"method": "fgr"})
    with pytest.raises(ValueError, match="refine_on clouds must have colour"):
        register(points, points, refine_on=(points[:, :3], points[:, :3]))
