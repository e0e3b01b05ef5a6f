"""jaxgng.analysis.walkable: walkable_area on a floor + table + box scene with a known free
floor area, and floor_frame (the world frame on the floor) on known answers and the
synthetic room."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxgng.analysis.walkable import estimate_up, floor_frame, walkable_area
from tests.helpers import truth_result

FLOOR = (4.0, 3.0)
BOX = (3.0, 2.2, 3.5, 2.7)  # the box's footprint (x0, y0, x1, y1) is not floor
FREE_FLOOR = FLOOR[0] * FLOOR[1] - (BOX[2] - BOX[0]) * (BOX[3] - BOX[1])


def surface(rng, origin, u, v, spacing):
    """Nodes on a rectangle, a jittered grid at ``spacing`` (like a map's evenly spread nodes)."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    nu = max(2, int(np.linalg.norm(u) / spacing))
    nv = max(2, int(np.linalg.norm(v) / spacing))
    a, b = np.meshgrid((np.arange(nu) + 0.5) / nu, (np.arange(nv) + 0.5) / nv, indexing="ij")
    a = a.ravel() + rng.uniform(-0.15, 0.15, a.size) / nu
    b = b.ravel() + rng.uniform(-0.15, 0.15, b.size) / nv
    return np.asarray(origin) + a[:, None] * u + b[:, None] * v


def scene_map(seed=0, spacing=0.08):
    """A map of the scene: nodes on its surfaces, edges between near neighbours (as CHL gives)."""
    rng = np.random.default_rng(seed)
    floor = surface(rng, (0, 0, 0), (FLOOR[0], 0, 0), (0, FLOOR[1], 0), spacing)
    x, y = floor[:, 0], floor[:, 1]
    floor = floor[~((x > BOX[0]) & (x < BOX[2]) & (y > BOX[1]) & (y < BOX[3]))]
    parts = {
        "floor": floor,
        "wall": surface(rng, (0, 3, 0), (4, 0, 0), (0, 0, 2.5), spacing),
        "side": surface(rng, (0, 0, 0), (0, 3, 0), (0, 0, 2.5), spacing),
        "table": surface(rng, (1.5, 1.0, 0.75), (1.2, 0, 0), (0, 0.8, 0), spacing),
        "box_front": surface(rng, (3.0, 2.2, 0), (0.5, 0, 0), (0, 0, 0.6), spacing),
        "box_top": surface(rng, (3.0, 2.2, 0.6), (0.5, 0, 0), (0, 0.5, 0), spacing),
        # a stray patch of floor-level nodes far from the room, too small to drive on
        "speck": surface(rng, (6.0, 6.0, 0), (0.2, 0, 0), (0, 0.2, 0), spacing),
    }
    labels = np.concatenate([np.full(len(p), name) for name, p in parts.items()])
    xyz = np.concatenate(list(parts.values()))
    xyz += rng.normal(scale=0.004, size=xyz.shape)
    rgb = rng.uniform(size=xyz.shape)
    pairs = cKDTree(xyz).query_pairs(1.6 * spacing, output_type="ndarray")
    return np.concatenate([xyz, rgb], 1).astype(np.float32), pairs.astype(np.int32), labels


def rotate(nodes, rotation):
    out = nodes.copy()
    out[:, :3] = nodes[:, :3] @ rotation.T + [0.3, -1.0, 2.0]
    return out


def test_floor_area_and_nodes_match_the_scene():
    nodes, edges, labels = scene_map()
    area = walkable_area(nodes, edges, up=(0, 0, 1))
    assert area.area == pytest.approx(FREE_FLOOR, rel=0.06)
    assert area.floor_height == pytest.approx(0.0, abs=0.01)
    floor = labels == "floor"
    # every walkable node is floor (not the table, the box top, the speck)
    assert set(labels[area.mask]) == {"floor"}
    assert area.mask[floor].mean() > 0.9  # nearly all floor nodes (a few by the walls tilt)
    assert area.components == 1
    # the subgraph: the map's edges between walkable nodes, re-indexed
    want = {tuple(sorted(e)) for e in edges if area.mask[e].all()}
    index = np.flatnonzero(area.mask)
    got = {tuple(sorted(index[e])) for e in area.edges}
    assert got == want
    np.testing.assert_array_equal(area.nodes, nodes[area.mask])


def test_rotated_scene_with_given_gravity_and_estimated_up():
    nodes, edges, labels = scene_map(seed=1)
    angle = np.deg2rad(35)
    rotation = np.array(
        [[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]]
    )
    turned = rotate(nodes, rotation)
    up = rotation @ [0, 0, 1]
    reference = walkable_area(nodes, edges, up=(0, 0, 1))
    for kwargs in ({"gravity": -up}, {}):
        area = walkable_area(turned, edges, **kwargs)
        np.testing.assert_array_equal(area.mask, reference.mask)
        assert area.area == pytest.approx(reference.area, rel=0.02)
        assert np.dot(area.up, up) > 0.999
    assert np.dot(estimate_up(turned[:, :3]), up) > 0.999


def test_no_floor_gives_an_empty_area():
    nodes, edges, labels = scene_map()
    wall = labels == "wall"
    keep = np.flatnonzero(wall)
    index = np.full(len(nodes), -1)
    index[keep] = np.arange(len(keep))
    sub = index[edges[wall[edges].all(1)]]
    area = walkable_area(nodes[keep], sub, up=(0, 0, 1))  # a wall: nothing is horizontal
    assert not area.mask.any() and area.area == 0.0 and len(area.edges) == 0


@pytest.mark.parametrize(
    "nodes, edges, kwargs, match",
    [
        (np.zeros((10, 4), np.float32), np.zeros((0, 2), int), {}, r"\[m, 3\]"),
        (np.zeros((2, 3), np.float32), np.zeros((0, 2), int), {}, "at least 4"),
        (np.zeros((10, 3), np.float32), np.array([[0, 10]]), {}, "outside"),
        (np.zeros((10, 3), np.float32), np.zeros((3,), float), {}, "integer"),
        (np.zeros((10, 3), np.float32), np.zeros((0, 2), int), {"up": (0, 0, 0)}, "non-zero"),
        (
            np.zeros((10, 3), np.float32),
            np.zeros((0, 2), int),
            {"up": (0, 0, 1), "gravity": (0, 0, -1)},
            "not both",
        ),
    ],
)
def test_walkable_area_rejects_bad_input(nodes, edges, kwargs, match):
    with pytest.raises(ValueError, match=match):
        walkable_area(nodes, edges, **kwargs)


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
