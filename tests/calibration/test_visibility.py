"""Dense agreement with free space (jaxgng.calibration.visibility) against plain geometric
references."""

import numpy as np
import pytest

from jaxgng.calibration.visibility import (
    MIN_SEEN,
    Agreement,
    CameraView,
    VisibilityConfig,
    align,
    pair_agreement,
)


def plane(z, half=1.0, step=0.02, colour=(0.5, 0.5, 0.5)):
    """f32[n, 6] a square grid of points at depth ``z`` (camera at the origin looking down +z)."""
    ticks = np.arange(-half, half + 1e-9, step)
    x, y = np.meshgrid(ticks, ticks)
    xyz = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    return np.concatenate([xyz, np.tile(colour, (len(xyz), 1))], axis=1).astype(np.float32)


def wall_view(**config):
    """A camera at the origin seeing a wall 2 m away (x, y in +-1 m), 1 cm dense cloud."""
    cfg = VisibilityConfig(max_points=100_000, **config)
    return CameraView(plane(2.0, step=0.02), plane(2.0, step=0.01), config=cfg)


def range_of_wall(xyz, z_wall=2.0, half=1.0):
    """The reference: the range the wall camera measures along the ray to each point (inf where
    the ray misses the wall), by intersecting the ray with the plane z = z_wall."""
    out = np.full(len(xyz), np.inf)
    for i, point in enumerate(xyz):
        if point[2] <= 0:
            continue
        hit = point * (z_wall / point[2])
        if abs(hit[0]) <= half and abs(hit[1]) <= half:
            out[i] = np.linalg.norm(hit)
    return out


def test_points_in_front_of_the_wall_contradict_and_points_behind_it_do_not():
    target = wall_view(edge_bins=0)
    rng = np.random.default_rng(0)
    inside = rng.uniform([-0.4, -0.4], [0.4, 0.4], size=(300, 2))
    in_front = np.column_stack([inside * 1.5 / 2.0, np.full(300, 1.5)])  # 0.5 m before it
    behind = np.column_stack([inside * 2.6 / 2.0, np.full(300, 2.6)])  # hidden by it
    source_xyz = np.concatenate([in_front, behind])
    source = np.concatenate([source_xyz, np.full((600, 3), 0.5)], axis=1).astype(np.float32)
    # a source view whose own normals are irrelevant here: none of its points lies on the wall
    view = CameraView(source, config=VisibilityConfig(max_points=100_000, edge_bins=0))
    got = view.agreement(target, np.eye(4), 0.03)
    measured = range_of_wall(source_xyz)
    ranges = np.linalg.norm(source_xyz, axis=1)
    margin = 0.05 + 0.03 * measured
    expected_free = np.isfinite(measured) & (ranges < measured - margin)
    assert got.points == 600 and got.matched == 0
    assert got.seen == int(np.isfinite(measured).sum()) == 600
    assert got.contradicting == int(expected_free.sum()) == 300
    assert got.contradiction == pytest.approx(0.5)


def test_a_surface_seen_from_its_back_contradicts_and_one_seen_from_the_front_matches():
    target = wall_view()
    patch = plane(2.0, half=0.3, step=0.02)
    front = CameraView(patch, config=VisibilityConfig(max_points=100_000))
    back = CameraView(patch, viewpoint=[0.0, 0.0, 4.0], config=VisibilityConfig(max_points=100_000))
    agree = front.agreement(target, np.eye(4), 0.03)
    assert agree.matched == agree.points == len(patch) and agree.contradicting == 0
    assert agree.color_matched == agree.matched  # same grey
    flipped = back.agreement(target, np.eye(4), 0.03)
    assert flipped.matched == 0 and flipped.contradicting == flipped.points == len(patch)


def test_the_edge_filter_forgives_a_point_just_beside_a_depth_edge():
    # the target sees a table edge at 1.5 m over a floor at 2.5 m; a source point that a pose a
    # little off puts just past the edge, at the table's height, is in free space only there
    near = plane(1.5, half=0.5, step=0.01)
    near = near[near[:, 0] <= 0.0]  # the table: x <= 0
    far = plane(2.5, half=1.2, step=0.01)
    far = far[far[:, 0] > 0.0 * 2.5 / 1.5 + 0.0]
    dense = np.concatenate([near, far])
    point = np.array([[0.01, 0.0, 1.5, 0.5, 0.5, 0.5]], np.float32)  # 1 cm past the edge
    source = CameraView(np.repeat(point, 16, axis=0) + np.float32(1e-4) * np.arange(16)[:, None])
    for bins, expected in ((0, True), (2, False)):
        target = CameraView(dense[::2], dense, config=VisibilityConfig(edge_bins=bins))
        got = source.agreement(target, np.eye(4), 0.005)
        assert (got.contradicting > 0) == expected, bins


def test_a_cloud_not_seen_from_its_viewpoint_has_no_free_space():
    one = wall_view()
    assert one.sees_free_space and one.hidden < 0.01
    # two parallel walls on the same rays: a fused cloud, not one camera's view
    both = np.concatenate([plane(1.5, step=0.01), plane(2.0, step=0.01)])
    fused = CameraView(both[::4], both)
    assert not fused.sees_free_space and fused.hidden > 0.3
    # nothing contradicts through it (its "free space" is not known), matching still counts
    source = CameraView(plane(1.0, half=0.3))
    got = source.agreement(fused, np.eye(4), 0.03)
    assert got.seen == 0 and got.contradicting == 0


def test_agreement_adds_and_its_ratios():
    a = Agreement(points=100, matched=40, color_matched=30, seen=80, contradicting=8)
    b = Agreement(points=50, matched=10, color_matched=10, seen=20, contradicting=0)
    total = a + b
    assert dataclass_tuple(total) == (150, 50, 40, 100, 8)
    assert total.overlap == pytest.approx(50 / 150) and total.colour == pytest.approx(0.8)
    assert total.contradiction == pytest.approx(0.08)
    assert Agreement().overlap == 0.0 and Agreement().contradiction == 0.0
    assert Agreement().colour == 1.0
    # few points seen are no evidence: counted over at least MIN_SEEN
    few = Agreement(points=10, matched=0, seen=10, contradicting=5)
    assert MIN_SEEN == 500 and few.contradiction == 0.5
    assert few.contradicts(0.009)  # 5 > 0.009 * 500
    assert not few.contradicts(0.01)  # 5 <= 0.01 * 500
    assert Agreement(seen=1000, contradicting=25).contradicts(0.02)


def dataclass_tuple(agreement):
    return (
        agreement.points,
        agreement.matched,
        agreement.color_matched,
        agreement.seen,
        agreement.contradicting,
    )


def corner_scene():
    """A room corner seen from the origin: floor, two walls and a box, 1 cm grid."""
    step = 0.01
    u = np.arange(-1.0, 1.0, step)
    a, b = np.meshgrid(u, u)
    floor = np.stack([a.ravel(), np.full(a.size, 1.0), b.ravel() + 2.5], 1)  # y = 1 (down)
    wall = np.stack([a.ravel(), b.ravel(), np.full(a.size, 3.5)], 1)  # z = 3.5
    side = np.stack([np.full(a.size, 1.0), a.ravel(), b.ravel() + 2.5], 1)  # x = 1
    box = np.stack([a.ravel() * 0.2 - 0.3, b.ravel() * 0.2 + 0.6, np.full(a.size, 2.4)], 1)
    xyz = np.concatenate([floor, wall, side, box])
    return np.concatenate([xyz, np.full((len(xyz), 3), 0.5)], axis=1).astype(np.float32)


def small_motion(degrees, shift):
    axis = np.array([0.3, 0.9, 0.2]) / np.linalg.norm([0.3, 0.9, 0.2])
    angle = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    motion = np.eye(4)
    motion[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    motion[:3, 3] = shift
    return motion


def test_align_recovers_a_small_motion_and_pair_agreement_sees_it():
    scene = corner_scene()
    truth = small_motion(2.0, [0.03, -0.02, 0.04])  # source -> target
    source_xyz = (scene[:, :3] - truth[:3, 3]) @ truth[:3, :3]  # the same surfaces, moved
    source = np.concatenate([source_xyz, scene[:, 3:]], axis=1).astype(np.float32)
    target_view = CameraView(scene[::2], scene)
    source_view = CameraView(source[::2], source, viewpoint=-truth[:3, :3].T @ truth[:3, 3])
    found = align(source_view, target_view, np.eye(4), [0.12, 0.06, 0.03, 0.02], iterations=30)
    delta = np.linalg.inv(truth) @ found
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 0.05 and np.linalg.norm(delta[:3, 3]) < 0.002
    at_truth = pair_agreement(source_view, target_view, found, 0.02)
    at_start = pair_agreement(source_view, target_view, np.eye(4), 0.02)
    assert at_truth.overlap > 0.95 > at_start.overlap
    assert at_truth.contradiction < 0.01


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"bin_size": 0.0}, "bin_size"),
        ({"margin": -1.0}, "margin"),
        ({"max_points": 2}, "max_points"),
        ({"margin_fraction": float("nan")}, "margin_fraction"),
    ],
)
def test_bad_visibility_config_is_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        VisibilityConfig(**kwargs)


def test_a_view_of_too_few_points_is_refused():
    with pytest.raises(ValueError, match="camera view needs"):
        CameraView(np.zeros((5, 3), np.float32))
