"""KD-tree queries in a spatial order: a permutation, neighbours next to each other, and the
same answers as the plain query, bit for bit."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxgng._util.curves import host_z_order
from jaxgng._util.geometry import query_in_order


def cloud(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2.0, 2.0, (n, 3)) * np.array([1.0, 0.5, 0.1])


def test_host_z_order_is_a_permutation_that_keeps_neighbours_together():
    xyz = cloud()
    order = host_z_order(xyz)
    assert order.dtype == np.int64
    np.testing.assert_array_equal(np.sort(order), np.arange(len(xyz)))
    # consecutive points along the curve are far closer than in the given (random) order
    along = np.linalg.norm(np.diff(xyz[order], axis=0), axis=1)
    given = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    assert np.median(along) < 0.2 * np.median(given)


@pytest.mark.parametrize("xyz", [np.zeros((0, 3)), np.ones((5, 3)), np.array([[1.0, 2.0, 3.0]])])
def test_host_z_order_of_empty_or_one_place(xyz):
    np.testing.assert_array_equal(np.sort(host_z_order(xyz)), np.arange(len(xyz)))


@pytest.mark.parametrize("kwargs", [dict(distance_upper_bound=0.05), dict(k=4), dict(k=1)])
def test_query_in_order_answers_as_the_plain_query(kwargs):
    points, queries = cloud(seed=1), cloud(1500, seed=2)
    tree = cKDTree(points)
    expected = tree.query(queries, **kwargs)
    got = query_in_order(tree, queries, host_z_order(queries), **kwargs)
    for e, g in zip(expected, got):
        assert e.dtype == g.dtype and e.shape == g.shape
        np.testing.assert_array_equal(e, g)
