"""Open3D in and out: PointClouds accepted everywhere, to_open3d, `fit --segments`, and a core
that imports without loading Open3D."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

import jaxgng
from jaxgng._util.open3d import open3d
from jaxgng.cli import main

SMALL = jaxgng.GNGConfig(max_nodes=64, n_starts=4, n_phases=3, chunk_size=128)


def points(seed=0, n=3000):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, 2))
    xyz = np.c_[a, 0.2 * np.sin(2 * a[:, 0])]
    rgb = (xyz - xyz.min(0)) / np.ptp(xyz, 0)
    return np.c_[xyz, rgb].astype(np.float32)


def point_cloud(array):
    o3d = open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(array[:, :3].astype(np.float64)))
    if array.shape[1] == 6:
        cloud.colors = o3d.utility.Vector3dVector(array[:, 3:].astype(np.float64))
    return cloud


def test_core_imports_fits_and_reads_ply_without_loading_open3d(tmp_path):
    code = (
        "import sys, numpy as np, jaxgng\n"
        "p = np.random.default_rng(0).uniform(0, 1, (600, 3)).astype(np.float32)\n"
        "cfg = jaxgng.GNGConfig(max_nodes=16, n_starts=2, n_phases=2)\n"
        "s = jaxgng.fit(p, seed=0, config=cfg)\n"
        "nodes, edges = jaxgng.export_graph(s)\n"
        "jaxgng.assign(p, nodes); jaxgng.clusters(nodes, edges)\n"
        "jaxgng.quantization_error(p, nodes)\n"
        "jaxgng.fit(p, seed=1, config=cfg, init=s)\n"
        # a binary PLY (what Open3D writes) is read with numpy
        "head = b'ply\\nformat binary_little_endian 1.0\\nelement vertex 600\\n'\n"
        "head += b''.join(b'property float %s\\n' % a for a in (b'x', b'y', b'z'))\n"
        "open(sys.argv[1], 'wb').write(head + b'end_header\\n' + p.astype('<f4').tobytes())\n"
        "assert (jaxgng.read_cloud(sys.argv[1]) == p).all()\n"
        "assert 'open3d' not in sys.modules, 'open3d was loaded'\n"
    )
    ply = tmp_path / "cloud.ply"
    done = subprocess.run([sys.executable, "-c", code, str(ply)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]


def test_point_cloud_in_gives_the_result_of_arrays():
    array = points(1)
    # Open3D stores float64: the same values once rounded to float32
    cloud = point_cloud(array)
    a = jaxgng.fit(array, seed=3, config=SMALL)
    b = jaxgng.fit(cloud, seed=3, config=SMALL)
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.edges, b.edges)
    nodes, _ = jaxgng.export_graph(a)
    for got, want in zip(jaxgng.assign(cloud, nodes), jaxgng.assign(array, nodes)):
        np.testing.assert_array_equal(got, want)
    assert jaxgng.quantization_error(cloud, nodes) == jaxgng.quantization_error(array, nodes)
    xyz_only = point_cloud(array[:, :3])
    assert jaxgng.prepare_points(xyz_only, SMALL).shape == (len(array), 3)
    padded, valid = jaxgng.pad_clouds([cloud, point_cloud(array[:2000])])
    want_padded, want_valid = jaxgng.pad_clouds([array, array[:2000]])
    np.testing.assert_array_equal(padded, want_padded)
    np.testing.assert_array_equal(valid, want_valid)
    from jaxgng.calibration.build import _check_clouds
    from jaxgng.registration import check_cloud

    np.testing.assert_array_equal(check_cloud(cloud), check_cloud(array))
    np.testing.assert_array_equal(_check_clouds([cloud])[0], array)


def test_empty_point_clouds_and_short_colours_are_refused():
    o3d = open3d()
    nodes = points(0)[:10]
    with pytest.raises(ValueError, match="empty"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # not numpy's "Mean of empty slice" and a nan
            jaxgng.quantization_error(o3d.geometry.PointCloud(), nodes)
    cloud = point_cloud(points(0))
    cloud.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors)[:100])
    assert not cloud.has_colors()  # Open3D's own answer: the colours would be dropped
    for call in (
        lambda: jaxgng.fit(cloud, seed=0, config=SMALL),
        lambda: jaxgng.assign(cloud, nodes),
        lambda: jaxgng.pad_clouds([cloud]),
    ):
        with pytest.raises(ValueError, match="100 colours for 3000 points"):
            call()


def test_register_takes_point_clouds():
    nodes, _ = jaxgng.export_graph(jaxgng.fit(points(2), seed=0, config=SMALL))
    options = dict(seed=0, max_iterations=2000, refine=False)
    got = jaxgng.register(point_cloud(nodes), point_cloud(nodes), **options)
    want = jaxgng.register(nodes, nodes, **options)
    np.testing.assert_array_equal(got.transform, want.transform)


def test_to_open3d_colours_nodes_and_edges():
    nodes = np.array(
        [[0, 0, 0, 1, 0, 0], [1, 0, 0, 0, 0, 1], [5, 0, 0, 0, 1, 0], [6, 0, 0, 0, 1, 0]],
        np.float32,
    )
    edges = np.array([[0, 1], [2, 3]])
    lines, cloud = jaxgng.to_open3d(nodes, edges)
    o3d = open3d()
    assert isinstance(lines, o3d.geometry.LineSet) and isinstance(cloud, o3d.geometry.PointCloud)
    np.testing.assert_allclose(np.asarray(cloud.points), nodes[:, :3])
    np.testing.assert_allclose(np.asarray(cloud.colors), nodes[:, 3:])
    np.testing.assert_array_equal(np.asarray(lines.lines), edges)
    np.testing.assert_allclose(np.asarray(lines.colors)[0], [0.5, 0, 0.5])
    # xyz nodes (or color="segments"): one colour per connected component
    lines, cloud = jaxgng.to_open3d(nodes[:, :3], edges)
    colours = np.asarray(cloud.colors)
    np.testing.assert_array_equal(colours[0], colours[1])
    assert not np.array_equal(colours[1], colours[2])
    np.testing.assert_allclose(np.asarray(lines.colors)[1], colours[2])
    with pytest.raises(ValueError, match="color must be"):
        jaxgng.to_open3d(nodes, edges, color="height")
    with pytest.raises(ValueError, match="needs nodes with colours"):
        jaxgng.to_open3d(nodes[:, :3], edges, color="rgb")
    with pytest.raises(ValueError, match="outside 0..3"):
        jaxgng.to_open3d(nodes, [[0, 9]])
    with pytest.raises(ValueError, match="empty"):
        jaxgng.to_open3d(np.zeros((0, 3), np.float32), [])


def test_fit_writes_segments_and_keeps_existing_files(tmp_path, capsys):
    from jaxgng.io import read_cloud, write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    source = write_cloud(tmp_path / "room.ply", room_cloud(5000, seed=1))
    out, seg, png = tmp_path / "room.npz", tmp_path / "seg.ply", tmp_path / "room.png"
    argv = ["fit", source, "-o", out, "--segments", seg, "--png", png, "--max-nodes", 150]
    code = main([str(a) for a in argv + ["--json"]])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and out.is_file() and seg.is_file() and png.is_file()
    cloud = read_cloud(source)
    written = read_cloud(seg)
    np.testing.assert_allclose(written[:, :3], cloud[:, :3])
    # every point has the colour of its nearest node's segment
    nodes, edges = jaxgng.export_graph(jaxgng.load_map(out))
    owner, _ = jaxgng.assign(cloud, nodes)
    want = jaxgng.segment_colors(jaxgng.clusters(nodes, edges))[owner]
    np.testing.assert_allclose(written[:, 3:], want, atol=1 / 255)
    assert summary["segments"] == int(jaxgng.clusters(nodes, edges).max() + 1)

    before = seg.read_bytes()
    out.unlink()
    code = main([str(a) for a in argv])
    assert code == 1 and "exists; pass --force" in capsys.readouterr().err
    assert seg.read_bytes() == before and not out.exists()  # nothing written half-way
    code = main([str(a) for a in argv[:4] + ["--segments", tmp_path / "seg.txt"]])
    assert code == 1 and "cloud file name" in capsys.readouterr().err
