"""jaxgng.viz.open3d_graph: to_open3d colours nodes and edges."""

import numpy as np
import pytest

import jaxgng
from jaxgng._util.open3d import open3d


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
