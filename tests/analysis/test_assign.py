"""jaxgng.analysis.assign: assign (exact nearest node) against a brute-force numpy search,
the quantization error, and the benchmark's smoke run."""

import numpy as np
import pytest

import jaxgng
from jaxgng.analysis import assign as assign_module


def brute_force(points, nodes):
    """Nearest node by a plain numpy search in float32, the lowest index winning ties.

    XLA may evaluate a squared distance with a fused multiply-add, one rounding less than
    numpy: distances agree to 1e-6, and random points have no near-ties that could flip.
    """
    p, w = points[:, :3].astype(np.float32), nodes[:, :3].astype(np.float32)
    d2 = np.zeros((len(p), len(w)), np.float32)
    for k in range(3):
        d2 += (p[:, k, None] - w[None, :, k]) ** 2
    return d2.argmin(axis=1), np.sqrt(d2.min(axis=1))


@pytest.mark.parametrize(
    "n_points, n_nodes, spread",
    [(1, 1, 1.0), (5000, 40, 1.0), (12000, 250, 0.05)],  # node counts share one padding
)
def test_assign_matches_brute_force(n_points, n_nodes, spread):
    rng = np.random.default_rng(n_points + n_nodes)
    # clustered points (most chunks search few candidates) plus scattered ones (fallback tiers)
    centres = rng.uniform(-3, 3, (20, 3))
    points = centres[rng.integers(0, 20, n_points)] + rng.normal(0, spread, (n_points, 3))
    points = np.c_[points, rng.uniform(0, 1, (n_points, 3))].astype(np.float32)
    nodes = points[rng.choice(n_points, n_nodes, replace=n_nodes > n_points), :3]
    nodes = (nodes + rng.normal(0, 0.01, nodes.shape)).astype(np.float32)
    index, distance = jaxgng.assign(points, nodes)
    want_index, want_distance = brute_force(points, nodes)
    assert index.dtype == np.int32 and distance.dtype == np.float32
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_allclose(distance, want_distance, rtol=1e-6)  # XLA may fuse to FMA
    qe = jaxgng.quantization_error(points, nodes)
    assert qe == pytest.approx(float(np.mean(want_distance, dtype=np.float64)), rel=1e-6)


def test_ties_go_to_the_lower_index_and_colour_is_ignored():
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3), -1).reshape(-1, 3)
    nodes = np.concatenate([grid, grid, grid + 0.5]).astype(np.float32)  # exact duplicates
    nodes = np.c_[nodes, np.random.default_rng(0).uniform(0, 1, (len(nodes), 3))]
    points = np.concatenate([grid, grid + 0.25]).astype(np.float32)  # on nodes, and midway
    index, distance = jaxgng.assign(points, nodes.astype(np.float32))
    want_index, want_distance = brute_force(points, nodes)
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_allclose(distance, want_distance, rtol=1e-6)
    assert (index[: len(grid)] < len(grid)).all()  # the first copy of a duplicated node wins


def test_all_tiers_are_exercised_and_exact(monkeypatch):
    # tiny tiers force chunks through every fallback, including the search of all nodes
    monkeypatch.setattr(assign_module, "_TIERS", (1, 4))
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, (5000, 3)).astype(np.float32)
    nodes = rng.uniform(-1, 1, (200, 3)).astype(np.float32)
    index, distance = jaxgng.assign(points, nodes)
    want_index, want_distance = brute_force(points, nodes)
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_allclose(distance, want_distance, rtol=1e-6)


def test_assign_reads_a_large_cloud_block_by_block(monkeypatch):
    """Memory beyond the input and the results is bounded: the points are read, cast and searched
    ``_BLOCK`` at a time (a warm assign of 10M float64 points added 648 MB in one piece)."""
    seen = []
    real = assign_module._curve_codes

    def watched(points):
        seen.append((len(points), points.dtype))
        return real(points)

    monkeypatch.setattr(assign_module, "_curve_codes", watched)
    monkeypatch.setattr(assign_module, "_BLOCK", 4096, raising=False)
    rng = np.random.default_rng(5)
    points = rng.uniform(-1, 1, (10_000, 6))  # float64, as Open3D and most files give
    nodes = rng.uniform(-1, 1, (40, 3)).astype(np.float32)
    index, distance = jaxgng.assign(points, nodes)
    assert max(n for n, _ in seen) <= 4096 and sum(n for n, _ in seen) == len(points)
    assert {dtype for _, dtype in seen} == {np.dtype(np.float32)}
    want_index, want_distance = brute_force(points, nodes)
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_allclose(distance, want_distance, rtol=1e-6)


def test_quantization_error_of_no_points_is_refused():
    nodes = np.ones((4, 3), np.float32)
    with pytest.raises(ValueError, match="points_xyz is empty"):
        jaxgng.quantization_error(np.zeros((0, 3), np.float32), nodes)


def test_assign_bad_input():
    points = np.zeros((10, 3), np.float32)
    nodes = np.ones((4, 3), np.float32)
    with pytest.raises(ValueError, match=r"\[N, 3\] or \[N, 6\]"):
        jaxgng.assign(np.zeros((10, 2), np.float32), nodes)
    with pytest.raises(ValueError, match=r"\[N, 3\] or \[N, 6\]"):
        jaxgng.assign(points, np.zeros(3, np.float32))
    with pytest.raises(TypeError, match="floats"):
        jaxgng.assign(np.zeros((10, 3), np.int32), nodes)
    bad = points.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="1 rows with NaN"):
        jaxgng.assign(bad, nodes)
    with pytest.raises(ValueError, match="nodes holds 1 rows with NaN"):
        jaxgng.assign(points, np.r_[nodes, [[np.inf, 0, 0]]].astype(np.float32))
    with pytest.raises(ValueError, match="empty"):
        jaxgng.assign(points, np.zeros((0, 3), np.float32))
    with pytest.raises(TypeError, match="export_graph"):
        jaxgng.assign(points, jaxgng.gng.state.empty_state(8, 3))
    with pytest.raises(TypeError, match="numpy or jax array"):
        jaxgng.assign("cloud.ply", nodes)
    index, distance = jaxgng.assign(np.zeros((0, 3), np.float32), nodes)
    assert index.shape == distance.shape == (0,)


def test_quantization_error_matches_brute_force():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(5000, 3)).astype(np.float32)
    nodes = rng.normal(size=(77, 3)).astype(np.float32)
    want = np.mean(np.min(np.linalg.norm(points[:, None] - nodes[None], axis=2), axis=1))
    assert jaxgng.quantization_error(points, nodes) == pytest.approx(want, rel=1e-5)
    with pytest.raises(ValueError, match="empty"):
        jaxgng.quantization_error(points, nodes[:0])


@pytest.mark.parametrize(
    "n_points, n_nodes, spread", [(1, 1, 1.0), (5000, 40, 1.0), (3000, 2, 0.05)]
)
def test_assign_on_host_gives_assigns_nodes(n_points, n_nodes, spread):
    rng = np.random.default_rng(n_points + n_nodes + 1)
    points = rng.normal(0, spread, (n_points, 3)) + rng.uniform(-3, 3, (n_points, 1))
    points = np.c_[points, rng.uniform(0, 1, (n_points, 3))].astype(np.float32)
    nodes = points[rng.choice(n_points, n_nodes, replace=n_nodes > n_points), :3] + 0.01
    index, distance = assign_module.assign_on_host(points, nodes)
    want_index, want_distance = jaxgng.assign(points, nodes)
    assert index.dtype == np.int32 and distance.dtype == np.float32
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_allclose(distance, want_distance, rtol=1e-6)  # XLA's multiply-adds


def test_assign_on_host_reads_a_large_cloud_block_by_block(monkeypatch):
    """The host search queries ``_HOST_BLOCK`` points at a time (its float64 temporaries made
    the QE report the peak of a `jaxgng fit` of the fused cloud) with the one-block answer."""
    rng = np.random.default_rng(11)
    points = rng.uniform(-1, 1, (10_000, 3))  # float64: each block is moved and cast alone
    nodes = rng.uniform(-1, 1, (40, 3)).astype(np.float32)
    whole = assign_module.assign_on_host(points, nodes)
    queried = []
    real = assign_module.shift

    def watched(block, origin):
        queried.append(len(block))
        return real(block, origin)

    monkeypatch.setattr(assign_module, "shift", watched)
    monkeypatch.setattr(assign_module, "_HOST_BLOCK", 4096)
    index, distance = assign_module.assign_on_host(points, nodes)
    assert queried[1:] == [4096, 4096, 1808]  # after the nodes' own move
    np.testing.assert_array_equal(index, whole[0])
    np.testing.assert_array_equal(distance, whole[1])
    np.testing.assert_array_equal(index, brute_force(points, nodes)[0])


def test_assign_on_host_ties_go_to_the_lower_index():
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3), -1).reshape(-1, 3)
    nodes = np.concatenate([grid, grid, grid + 0.5]).astype(np.float32)  # exact duplicates
    points = np.concatenate([grid, grid + 0.25]).astype(np.float32)  # on nodes, and 3-way ties
    index, distance = assign_module.assign_on_host(points, nodes)
    want_index, want_distance = brute_force(points, nodes)
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_allclose(distance, want_distance, rtol=1e-6)


def test_assign_on_host_far_from_the_origin_and_bad_input():
    rng = np.random.default_rng(7)
    offset = np.array([5e5, 4.5e6, 100.0])
    points = rng.uniform(-2, 2, (4000, 3))
    nodes = points[::50] + 0.003
    index, distance = assign_module.assign_on_host(points + offset, nodes + offset)
    want_index, want_distance = brute_force(points, nodes)  # the same cloud at the origin
    np.testing.assert_array_equal(index, want_index)
    np.testing.assert_allclose(distance, want_distance, rtol=1e-4)
    with pytest.raises(ValueError, match="empty"):
        assign_module.assign_on_host(points, np.zeros((0, 3), np.float32))
    with pytest.raises(ValueError, match=r"\[N, 3\] or \[N, 6\]"):
        assign_module.assign_on_host(np.zeros((10, 2), np.float32), nodes)
