"""Baselines of Tables 4 and 5: Fritzke's GNG against a numpy loop, coverage, count searches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng.baselines import (
    BatchGNGConfig,
    FCMBLGNGConfig,
    StandardGNGConfig,
    dbl_gng,
    fast_ms_bl_gng,
    fcm_bl_gng,
    ms_bl_gng,
    octree_to_count,
    standard_gng,
    voxel_to_count,
)
from jaxgng.baselines import fcm_bl as fcm_module
from jaxgng.baselines.ms_bl import BatchCarry, learn_batch_jit
from jaxgng.baselines.standard import _epoch, initial_carry
from jaxgng.scenes.synthetic import room_cloud
from tests.reference_gng import reference_gng


@pytest.fixture(scope="module")
def room():
    return room_cloud(4000, seed=3)


def random_subset_qe(cloud, n, seed=0):
    """The QE of n points drawn at random from the cloud: a map must cover at least as well."""
    rows = np.random.default_rng(seed).choice(len(cloud), n, replace=False)
    return jaxgng.quantization_error(cloud, cloud[rows])


def check_graph(state, cloud):
    nodes, edges = jaxgng.export_graph(state)
    assert np.isfinite(np.asarray(state.weights)).all()
    adjacency = np.asarray(state.edges)
    active = np.asarray(state.active)
    assert (adjacency == adjacency.T).all() and not adjacency.diagonal().any()
    assert not adjacency[~active].any()
    assert len(edges) and edges.max() < len(nodes)
    return nodes


@pytest.mark.parametrize("seed", [0, 1])
def test_standard_gng_matches_numpy_reference_step_for_step(seed):
    rng = np.random.default_rng(seed)
    samples = rng.uniform(size=(900, 3)).astype(np.float32)
    cfg = StandardGNGConfig(max_nodes=24, max_age=12, insert_every=30)
    carry = initial_carry(jnp.asarray(samples[0]), jnp.asarray(samples[1]), cfg.max_nodes)
    order = jnp.arange(len(samples), dtype=jnp.int32)
    carry = _epoch(carry, jnp.asarray(samples), order, cfg)
    w, err, active, age = reference_gng(
        samples[0].astype(np.float64),
        samples[1].astype(np.float64),
        samples.astype(np.float64),
        cfg,
        cfg.max_nodes,
    )
    np.testing.assert_array_equal(np.asarray(carry.active), active)
    assert active.sum() == cfg.max_nodes  # the run grew to capacity and kept deleting edges
    np.testing.assert_array_equal(
        np.asarray(carry.ages()), np.where(active[:, None] & active, age, -1)
    )
    np.testing.assert_allclose(np.asarray(carry.weights)[active], w[active], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(carry.error)[active], err[active], rtol=1e-3, atol=1e-6)


def test_standard_gng_reaches_target_and_covers(room):
    cfg = StandardGNGConfig(max_nodes=150)
    state, info = standard_gng(room, seed=0, config=cfg, return_info=True)
    nodes = check_graph(state, room)
    assert info.reached_capacity and len(nodes) == 150
    assert jaxgng.quantization_error(room, nodes) < random_subset_qe(room, 150)
    again = standard_gng(room, seed=0, config=cfg)
    np.testing.assert_array_equal(np.asarray(again.weights), np.asarray(state.weights))


def test_dbl_gng_reaches_target_and_covers(room):
    cfg = jaxgng.GNGConfig(max_nodes=150, n_starts=10)
    state, info = dbl_gng(room, seed=0, config=cfg, return_info=True)
    nodes = check_graph(state, room)
    assert info.reached_capacity and len(nodes) >= 150
    assert jaxgng.quantization_error(room, nodes) < random_subset_qe(room, len(nodes))


def test_bad_input_names_the_fix(room):
    with pytest.raises(ValueError, match=r"\[D, 3\]"):
        standard_gng(room[:, :4])
    with pytest.raises(TypeError, match="StandardGNGConfig"):
        standard_gng(room, config=jaxgng.GNGConfig())
    with pytest.raises(ValueError, match="eps_winner"):
        StandardGNGConfig(eps_winner=2.0)
    with pytest.raises(ValueError, match="time_limit_s"):
        dbl_gng(room, time_limit_s=-1)
    with pytest.raises(ValueError, match="needs at least"):
        standard_gng(room[:10])
    with pytest.raises(ValueError, match="target"):
        voxel_to_count(room, 10**6)


def test_voxel_and_octree_land_within_two_percent(room):
    voxel = voxel_to_count(room, 300)
    assert abs(len(voxel.points) - 300) <= 6
    octree = octree_to_count(room, 300)
    assert abs(len(octree.points) - 300) <= 6
    for got in (voxel.points, octree.points):
        assert got.shape[1] == 6 and np.isfinite(got).all()


@pytest.fixture(scope="module")
def room6000():
    return room_cloud(6000, seed=5)


# Small schedules keep compilation short (one program per mini-batch size).
BATCH_METHODS = {
    "ms_bl": (ms_bl_gng, BatchGNGConfig(max_nodes=100, n_scales=4)),
    "fast_ms_bl": (fast_ms_bl_gng, BatchGNGConfig(max_nodes=100, n_scales=4)),
    "fcm_bl": (fcm_bl_gng, FCMBLGNGConfig(max_nodes=100, n_initial=5)),
}


@pytest.mark.parametrize("name", sorted(BATCH_METHODS))
def test_batch_baseline_reaches_target_covers_and_repeats(name, room6000):
    method, cfg = BATCH_METHODS[name]
    state, info = method(room6000, seed=1, config=cfg, return_info=True)
    nodes = check_graph(state, room6000)
    assert info.reached_capacity and info.nodes == len(nodes) == 100
    assert not info.stopped_by_time
    assert jaxgng.quantization_error(room6000, nodes) < random_subset_qe(room6000, len(nodes))
    free = ~np.asarray(state.active)
    assert not np.asarray(state.weights)[free].any()
    again = method(room6000, seed=1, config=cfg)
    np.testing.assert_array_equal(np.asarray(again.weights), np.asarray(state.weights))
    np.testing.assert_array_equal(np.asarray(again.edges), np.asarray(state.edges))
    other = method(room6000, seed=2, config=cfg)
    assert not np.array_equal(np.asarray(other.weights), np.asarray(state.weights))


def reference_bl_iteration(w, err, active, age, x, cfg):
    """One BL-GNG mini-batch, written as a plain loop over nodes (no add-if-silent)."""
    m = len(w)
    d = ((x[:, None, :3] - w[None, :, :3]) ** 2).sum(-1)
    d[:, ~active] = np.inf
    s1 = d.argmin(1)
    d_other = d.copy()
    d_other[np.arange(len(x)), s1] = np.inf
    s2 = d_other.argmin(1)
    edge = age != -1
    new_w = w.copy()
    for i in range(m):
        won = x[s1 == i]
        if len(won):
            new_w[i] += cfg.eps_winner * (won.mean(0) - w[i])
        near = x[edge[s1, i]]
        if len(near):
            new_w[i] += cfg.eps_neighbour * (near.mean(0) - w[i])
    age = age.copy()
    won_any = np.bincount(s1, minlength=m) > 0
    for i in range(m):
        for j in range(m):
            if age[i, j] != -1 and (won_any[i] or won_any[j]):
                age[i, j] += 1
    for a, b in zip(s1, s2):
        age[a, b] = age[b, a] = 0
    age[age > cfg.max_age] = -1
    linked = (age != -1).any(1)
    keep = active & linked if (active & linked).sum() >= 2 else active.copy()
    age[~keep] = -1
    age[:, ~keep] = -1
    err = err + np.bincount(s1, weights=d[np.arange(len(x)), s1], minlength=m)
    err[~keep] = 0
    new_w[~keep] = 0
    q = int(np.argmax(np.where(keep, err, -np.inf)))
    f = int(np.argmax(np.where(age[q] != -1, err, -np.inf)))
    r = int(np.argmin(keep))
    new_w[r] = (new_w[q] + new_w[f]) / 2
    age[q, f] = age[f, q] = -1
    age[q, r] = age[r, q] = age[f, r] = age[r, f] = 0
    err[q] *= cfg.alpha
    err[f] *= cfg.alpha
    err[r] = err[q]
    keep[r] = True
    return new_w, err * cfg.decay, keep, age


def test_bl_iteration_matches_numpy_loop():
    rng = np.random.default_rng(4)
    m = 12
    x = rng.uniform(size=(200, 3)).astype(np.float32)
    w = np.zeros((m, 3), np.float32)
    w[:8] = rng.uniform(size=(8, 3))
    active = np.arange(m) < 8
    age = np.full((m, m), -1, np.int32)
    for a, b, g in [(0, 1, 3), (1, 2, 9), (2, 3, 0), (4, 5, 1), (6, 7, 2), (0, 7, 8)]:
        age[a, b] = age[b, a] = g
    err = rng.uniform(size=m).astype(np.float32) * active
    cfg = BatchGNGConfig(max_nodes=m, max_age=9, chunk_size=64)
    carry = BatchCarry(*(jnp.asarray(a) for a in (w, err, active, age)))
    got = learn_batch_jit(carry, jnp.asarray(x), cfg)  # 200 points: 4 blocks, the last padded
    want_w, want_err, want_active, want_age = reference_bl_iteration(
        w.astype(np.float64), err.astype(np.float64), active, age, x.astype(np.float64), cfg
    )
    np.testing.assert_array_equal(np.asarray(got.active), want_active)
    np.testing.assert_array_equal(np.asarray(got.age), want_age)
    np.testing.assert_allclose(np.asarray(got.weights), want_w, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got.error), want_err, rtol=1e-4, atol=1e-6)


def test_fcm_epoch_matches_numpy_fuzzy_c_means():
    rng = np.random.default_rng(6)
    m, fuzz = 10, 2.0
    x = rng.uniform(size=(300, 6)).astype(np.float32)
    w = np.zeros((m, 6), np.float32)
    w[:6] = x[:6] + 0.01
    active = np.arange(m) < 6
    cfg = FCMBLGNGConfig(max_nodes=m, n_initial=6, fuzzifier=fuzz, chunk_size=128)
    got_w, _, got_active, got_age = fcm_module._epoch(
        jnp.asarray(w),
        jnp.zeros((m,), jnp.float32),
        jnp.asarray(active),
        jnp.full((m, m), -1, jnp.int32),
        jnp.asarray(x),
        cfg,
    )
    xd = x.astype(np.float64)
    dist = np.sqrt(((xd[:, None, :3] - w[None, :6, :3]) ** 2).sum(-1))
    u = 1.0 / ((dist[:, :, None] / dist[:, None, :]) ** (2 / (fuzz - 1))).sum(-1)
    centroid = (u**fuzz).T @ xd / (u**fuzz).sum(0)[:, None]
    got_w = np.asarray(got_w)
    np.testing.assert_allclose(got_w[:6], centroid, rtol=1e-4, atol=1e-5)
    # The epoch's edges are its winner / second-winner pairs, plus one inserted node.
    s = np.argsort(dist, axis=1)
    pairs = np.zeros((m, m), bool)
    pairs[s[:, 0], s[:, 1]] = pairs[s[:, 1], s[:, 0]] = True
    got_edges = np.asarray(got_age) != -1
    assert np.asarray(got_active).sum() == 7
    assert (got_edges[:6, :6] <= pairs[:6, :6]).all()
    assert got_edges[6, :6].sum() == 2  # the new node joins q and f


def test_fcm_bl_stops_at_time_limit_and_says_so(room6000):
    cfg = FCMBLGNGConfig(max_nodes=100, n_initial=5)
    state, info = fcm_bl_gng(room6000, config=cfg, time_limit_s=0, return_info=True)
    assert info.epochs == 1 and info.nodes == 6 == int(state.n_active())
    assert info.stopped_by_time and not info.reached_capacity


def test_batch_baselines_bad_input_names_the_fix(room6000):
    with pytest.raises(TypeError, match="BatchGNGConfig"):
        ms_bl_gng(room6000, config=FCMBLGNGConfig())
    with pytest.raises(TypeError, match="FCMBLGNGConfig"):
        fcm_bl_gng(room6000, config=BatchGNGConfig())
    with pytest.raises(ValueError, match="silent_factor"):
        BatchGNGConfig(silent_factor=0)
    with pytest.raises(ValueError, match="fuzzifier"):
        FCMBLGNGConfig(fuzzifier=1.0)
    with pytest.raises(ValueError, match="n_initial"):
        FCMBLGNGConfig(n_initial=2)
    with pytest.raises(ValueError, match="needs at least"):
        fast_ms_bl_gng(room6000[:20])
    with pytest.raises(ValueError, match=r"\[D, 3\]"):
        fcm_bl_gng(room6000[:, :5])
    with pytest.raises(ValueError, match="give seed or key"):
        ms_bl_gng(room6000, seed=1, key=jax.random.key(1))
