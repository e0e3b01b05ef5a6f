"""Registration on topological maps (section 4.1) against known transforms and real ground truth."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxgng
from jaxgng import registration as reg
from jaxgng.io import read_cloud
from jaxgng.registration import RegistrationResult, estimate_normals_and_features, register
from jaxgng.synthetic import room_cloud

ROOT = Path(__file__).resolve().parent.parent
ROOM_CENTRE = np.array([2.0, 1.5, 1.2])  # a sensor position inside the synthetic room


def rigid(angle_deg, axis, translation):
    """4x4 rotation about ``axis`` by ``angle_deg`` (Rodrigues), then ``translation``."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angle = np.radians(angle_deg)
    transform = np.eye(4)
    transform[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    transform[:3, 3] = translation
    return transform


def pose_errors(estimate, truth):
    """(degrees, metres); rotations projected onto SO(3) first (the data README's advice)."""

    def project(rotation):
        u, _, vt = np.linalg.svd(rotation)
        return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt

    delta = project(estimate[:3, :3]).T @ project(truth[:3, :3])
    angle = np.degrees(np.arccos(np.clip((np.trace(delta) - 1) / 2, -1, 1)))
    return float(angle), float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]))


def read_gt(path, source, target):
    rows = [line.split() for line in Path(path).read_text().splitlines() if line.strip()]
    for i in range(0, len(rows), 5):
        if (int(rows[i][0]), int(rows[i][1])) == (source, target):
            return np.array([[float(v) for v in row] for row in rows[i + 1 : i + 5]])
    raise KeyError((source, target))


# Every map of this file is fitted to a cloud of FIT_POINTS points with the default config, so
# the whole file compiles the fit once.
FIT_POINTS = 50_000


def fit_map(cloud, seed):
    """2000-node GNG map of a random FIT_POINTS-point subset of ``cloud``."""
    rng = np.random.default_rng(seed)
    subset = cloud[rng.permutation(len(cloud))[:FIT_POINTS]]
    return np.asarray(jaxgng.export_graph(jaxgng.fit(subset, seed=seed))[0])


@pytest.fixture(scope="module")
def room_maps():
    """Two GNG maps of two independent samplings of the synthetic room."""
    return [fit_map(room_cloud(FIT_POINTS, seed=seed), seed) for seed in (1, 2)]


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
        (np.zeros((10, 3)), np.zeros((10, 3)), ValueError, "no colours"),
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
    o3d = reg.open3d()  # an Open3D cloud is taken, but needs colours
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[:, :3].astype(np.float64)))
    with pytest.raises(ValueError, match="no colours"):
        register(pcd, points)


def test_degenerate_small_inputs_do_not_crash():
    points = np.random.default_rng(2).uniform(0, 1, (5, 6))
    result = register(points, points, seed=0)
    assert np.all(np.isfinite(result.transform)) and isinstance(result.success, bool)


def test_table6_smoke_runs(tmp_path):
    completed = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "table6_calibration.py"),
            "--smoke",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    assert (tmp_path / "table6.md").read_text().count("| synthetic |") == 5
    assert (tmp_path / "table6.json").is_file()
    assert list(tmp_path.glob("pair_*.png"))
