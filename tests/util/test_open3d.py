"""jaxgng._util.open3d: Open3D PointClouds accepted everywhere arrays are, and a core that
imports, fits and reads PLY without loading Open3D."""

import subprocess
import sys
import warnings

import numpy as np
import pytest

import jaxgng
from jaxgng._util.open3d import open3d
from tests.helpers import SMALL
from tests.helpers import cloud as points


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
