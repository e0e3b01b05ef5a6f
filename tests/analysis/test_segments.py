"""jaxgng.analysis.segments: clusters on hand-built and random graphs, segment colours."""

import numpy as np
import pytest

import jaxgng


def test_clusters_of_a_hand_built_graph():
    nodes = np.zeros((10, 3), np.float32)
    # components: {0, 1, 2, 3} (size 4), {4, 5, 6} (3), {7, 8} (2), {9} (1); given unordered
    edges = np.array([[1, 0], [2, 1], [3, 2], [6, 4], [5, 6], [8, 7], [2, 3]])
    np.testing.assert_array_equal(jaxgng.clusters(nodes, edges), [0, 0, 0, 0, 1, 1, 1, 2, 2, 3])
    np.testing.assert_array_equal(
        jaxgng.clusters(nodes, edges, min_size=3), [0, 0, 0, 0, 1, 1, 1, -1, -1, -1]
    )
    # equal sizes: the component holding the lower node index comes first
    tie = np.array([[2, 3], [0, 1]])
    np.testing.assert_array_equal(jaxgng.clusters(nodes[:4], tie), [0, 0, 1, 1])
    np.testing.assert_array_equal(jaxgng.clusters(nodes[:3], np.zeros((0, 2), int)), [0, 1, 2])


def test_clusters_match_a_union_find_on_random_graphs():
    rng = np.random.default_rng(5)
    for _ in range(5):
        m = int(rng.integers(5, 60))
        edges = rng.integers(0, m, (int(rng.integers(0, m)), 2))
        parent = list(range(m))

        def root(i, parent=parent):
            while parent[i] != i:
                i = parent[i]
            return i

        for a, b in edges:
            parent[root(a)] = root(b)
        roots = np.array([root(i) for i in range(m)])
        labels = jaxgng.clusters(np.zeros((m, 3), np.float32), edges)
        # same partition, and labels ordered by size (largest first)
        for i in range(m):
            np.testing.assert_array_equal(labels == labels[i], roots == roots[i])
        sizes = np.bincount(labels)
        assert (np.diff(sizes) <= 0).all()


def test_clusters_and_colors_bad_input():
    nodes = np.zeros((4, 3), np.float32)
    with pytest.raises(ValueError, match="outside 0..3"):
        jaxgng.clusters(nodes, [[0, 4]])
    with pytest.raises(ValueError, match=r"\[k, 2\]"):
        jaxgng.clusters(nodes, [[0, 1, 2]])
    with pytest.raises(TypeError, match="integer"):
        jaxgng.clusters(nodes, np.array([[0.0, 1.0]]))
    with pytest.raises(ValueError, match="empty"):
        jaxgng.clusters(np.zeros((0, 3), np.float32), [])
    with pytest.raises(ValueError, match="NaN"):
        jaxgng.clusters(np.full((4, 3), np.nan, np.float32), [[0, 1]])
    with pytest.raises(ValueError, match="min_size"):
        jaxgng.clusters(nodes, [[0, 1]], min_size=0)
    with pytest.raises(TypeError, match="export_graph"):
        jaxgng.clusters(jaxgng.gng.state.empty_state(8, 3), [])
    colours = jaxgng.segment_colors(np.array([0, 1, -1, 0, 21]))
    assert colours.shape == (5, 3) and ((0 <= colours) & (colours <= 1)).all()
    np.testing.assert_array_equal(colours[0], colours[3])
    assert not np.array_equal(colours[0], colours[1])
    np.testing.assert_allclose(colours[2], 0.6)
    with pytest.raises(ValueError, match="labels"):
        jaxgng.segment_colors(np.array([0.5]))
