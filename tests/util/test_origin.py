"""Clouds far from the origin (survey, LiDAR, GIS coordinates) give the map they give at the
origin: fit, fit_batch, continuation, export_graph, assign, the QE, saved maps, PLY files."""

import warnings

import numpy as np
import pytest

import jaxgng
from jaxgng.io import export_graph_ply, load_map, read_cloud, save_map
from jaxgng.io.ply import read_ply_vertices
from tests.helpers import SMALL

# the offsets, and UTM-like coordinates (easting, northing, height)
OFFSETS = {
    "1e4": np.array([1e4, 1e4, 1e4]),
    "1e6": np.array([1e6, 1e6, 1e6]),
    "utm": np.array([5e5, 4.5e6, 100.0]),
}


def origin_cloud():
    """f64[3000, 6] near the origin, mean within 0.5 m of it, on a 2^-20 m grid: adding and
    removing a whole-metre offset below 2^32 m is exact in float64, so each offset's cloud
    holds the same coordinates, moved."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (3000, 2))
    xyz = np.c_[a, 0.2 * np.sin(2 * a[:, 0])]
    xyz = np.round((xyz - xyz.mean(0)) * 2**20) / 2**20
    rgb = np.round((xyz - xyz.min(0)) / np.ptp(xyz, 0) * 255) / 255
    return np.c_[xyz, rgb]


def moved(cloud, offset):
    out = cloud.copy()
    out[:, :3] += offset
    return out


@pytest.fixture(scope="module")
def at_origin():
    cloud = origin_cloud()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a small map may stop short of max_nodes
        state = jaxgng.fit(cloud, seed=0, config=SMALL)
    return cloud, state, *jaxgng.export_graph(state)


def fit_quietly(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return jaxgng.fit(*args, **kwargs)


def test_a_cloud_near_the_origin_is_fitted_where_it_is(at_origin):
    from jaxgng._util.origin import NEAR, choose_origin

    cloud, state, nodes, _ = at_origin
    assert state.origin is None and nodes.dtype == np.float32  # as jaxgng always did
    assert choose_origin(cloud[:, :3]) is None
    # the rule: the mean, rounded to whole metres, once it lies NEAR (256 m) or farther out
    assert choose_origin(cloud[:, :3] + NEAR - 1) is None
    np.testing.assert_array_equal(choose_origin(cloud[:, :3] + [0, 0, NEAR + 0.2]), [0, 0, NEAR])
    np.testing.assert_array_equal(choose_origin(cloud[:, :3] + [-300.4, 0, 7.6]), [-300, 0, 8])


@pytest.mark.parametrize("name", list(OFFSETS))
def test_fit_far_from_the_origin_gives_the_map_at_the_origin(at_origin, name):
    cloud, _, nodes0, edges0 = at_origin
    offset = OFFSETS[name]
    far = moved(cloud, offset)
    state = fit_quietly(far, seed=0, config=SMALL)
    nodes, edges = jaxgng.export_graph(state)
    assert nodes.dtype == np.float64  # float32 would round a UTM northing to 0.5 m
    np.testing.assert_array_equal(edges, edges0)
    # the same map, up to the float32 rounding of its node positions
    np.testing.assert_allclose(nodes[:, :3] - offset, nodes0[:, :3], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(nodes[:, 3:], nodes0[:, 3:])
    qe0 = jaxgng.quantization_error(cloud, nodes0)
    assert jaxgng.quantization_error(far, nodes) == pytest.approx(qe0, rel=1e-6)
    index0, distance0 = jaxgng.assign(cloud, nodes0)
    index, distance = jaxgng.assign(far, nodes)
    np.testing.assert_array_equal(index, index0)
    np.testing.assert_allclose(distance, distance0, rtol=0, atol=1e-6)
    assert np.all(distance[np.arange(len(far)) % 7 == 0] > 0)  # not the 0.0 everywhere


def test_far_float32_coordinates_are_fitted_centred_with_a_warning(at_origin):
    """float32 has already rounded a UTM northing to 0.5 m: the fit says so, then learns the
    rounded cloud about its origin (not the issue's 3-node map)."""
    cloud = moved(at_origin[0], OFFSETS["utm"]).astype(np.float32)
    with pytest.warns(UserWarning, match=r"points: float32 coordinates 4.5e\+06 m .* 0.5 m"):
        state = jaxgng.fit(cloud, seed=0, config=SMALL)
    nodes, _ = jaxgng.export_graph(state)
    assert len(nodes) > 30 and nodes.dtype == np.float64
    assert jaxgng.quantization_error(cloud, nodes) < 2 * jaxgng.quantization_error(*at_origin[::2])


def test_fit_batch_centres_each_camera_as_fit_does(at_origin):
    cloud, _, nodes0, edges0 = at_origin
    offsets = [np.zeros(3), *OFFSETS.values()]
    padded, valid = jaxgng.pad_clouds([moved(cloud, o) for o in offsets])
    assert padded.dtype == np.float64  # the far clouds are not rounded by padding
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        batch = jaxgng.fit_batch(padded, valid, seeds=[0] * len(offsets), config=SMALL)
    np.testing.assert_array_equal(np.asarray(batch.origin), np.array(offsets, np.float32))
    for c, offset in enumerate(offsets):
        nodes, edges = jaxgng.export_graph(jaxgng.select(batch, c))
        assert nodes.dtype == (np.float32 if c == 0 else np.float64)
        np.testing.assert_array_equal(edges, edges0)
        np.testing.assert_allclose(nodes[:, :3] - offset, nodes0[:, :3], rtol=0, atol=1e-6)


def test_a_continued_far_map_keeps_its_origin(at_origin):
    cloud, state0, _, _ = at_origin
    offset = OFFSETS["utm"]
    far_state = fit_quietly(moved(cloud, offset), seed=0, config=SMALL)
    # the next frame, a few metres on: the map keeps its origin, so its nodes never move
    step = np.array([2.0, -3.0, 0.0])
    again = fit_quietly(moved(cloud, offset + step), seed=1, config=SMALL, init=far_state)
    np.testing.assert_array_equal(np.asarray(again.origin), np.asarray(far_state.origin))
    nodes = jaxgng.export_graph(again)[0]
    assert nodes.dtype == np.float64 and len(nodes) > 2
    near = fit_quietly(cloud + np.r_[step, 0, 0, 0], seed=1, config=SMALL, init=state0)
    np.testing.assert_allclose(
        nodes[:, :3] - offset, jaxgng.export_graph(near)[0][:, :3], rtol=0, atol=1e-6
    )


def test_saved_far_maps_and_ply_exports_keep_the_offset(at_origin, tmp_path):
    cloud, _, nodes0, edges0 = at_origin
    offset = OFFSETS["utm"]
    state = fit_quietly(moved(cloud, offset), seed=0, config=SMALL)
    nodes, edges = jaxgng.export_graph(state)
    loaded = load_map(save_map(tmp_path / "map.npz", state))
    np.testing.assert_array_equal(np.asarray(loaded.origin), np.asarray(state.origin))
    np.testing.assert_array_equal(jaxgng.export_graph(loaded)[0], nodes)
    # (nodes, edges) as export_graph gives them: float64 nodes are stored about their origin
    pair = load_map(save_map(tmp_path / "pair.npz", (nodes, edges)))
    np.testing.assert_allclose(jaxgng.export_graph(pair)[0], nodes, rtol=0, atol=1e-9)
    with np.load(tmp_path / "map.npz") as archive:
        assert int(archive["version"]) == 2  # an older jaxgng refuses it, not misplaces it
    with np.load(save_map(tmp_path / "near.npz", at_origin[1])) as archive:
        assert int(archive["version"]) == 1 and "origin" not in archive.files
    ply = export_graph_ply(tmp_path / "map.ply", nodes, edges)
    back = read_ply_vertices(ply)
    assert back.dtype == np.float64
    np.testing.assert_array_equal(back[:, :3], nodes[:, :3])
    near_ply = export_graph_ply(tmp_path / "near.ply", nodes0, edges0)
    assert b"property float x" in near_ply.read_bytes()[:400]


def test_far_double_clouds_are_read_without_rounding(tmp_path):
    cloud = moved(origin_cloud(), OFFSETS["utm"])
    head = b"ply\nformat binary_little_endian 1.0\nelement vertex %d\n" % len(cloud)
    head += b"".join(b"property double %s\n" % a for a in (b"x", b"y", b"z"))
    head += b"".join(b"property uchar %s\n" % c for c in (b"red", b"green", b"blue"))
    rows = np.zeros(len(cloud), [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("rgb", "u1", 3)])
    rows["x"], rows["y"], rows["z"] = cloud[:, 0], cloud[:, 1], cloud[:, 2]
    rows["rgb"] = np.round(cloud[:, 3:] * 255)
    path = tmp_path / "far.ply"
    path.write_bytes(head + b"end_header\n" + rows.tobytes())
    read = read_cloud(path)
    assert read.dtype == np.float64
    np.testing.assert_array_equal(read[:, :3], cloud[:, :3])
    np.testing.assert_array_equal(read[:, 3:], cloud[:, 3:].astype(np.float32))


def test_an_open3d_cloud_far_from_the_origin_keeps_its_detail(at_origin):
    from jaxgng._util.open3d import as_points, open3d

    o3d = open3d()
    cloud = moved(at_origin[0], OFFSETS["1e6"])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[:, :3]))
    pcd.colors = o3d.utility.Vector3dVector(cloud[:, 3:])
    np.testing.assert_array_equal(as_points(pcd), cloud)
