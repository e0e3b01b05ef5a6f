"""Maps that keep learning: fit(..., init=state) and fit_batch(..., init=states)."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxgng
from jaxgng.gng.continuation import SAMPLE_PER_NODE, SEED_SPACINGS, continued_phases, refresh
from tests.helpers import SMALL


def patch(shift, seed, n=3000):
    """A coloured, gently curved 2 x 2 m patch starting at x = shift."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2, (n, 2)) + [shift, 0.0]
    xyz = np.c_[a, 0.2 * np.sin(2 * a[:, 0])]
    rgb = np.clip((xyz - [-1, 0, -0.2]) / [5, 2, 0.4], 0, 1)
    return np.c_[xyz, rgb].astype(np.float32)


def check_invariants(state):
    edges, active = np.asarray(state.edges), np.asarray(state.active)
    assert (edges == edges.T).all() and not edges.diagonal().any()
    assert not edges[~active].any()
    assert np.isfinite(np.asarray(state.weights)).all()


@pytest.fixture(scope="module")
def maps():
    old = patch(0.0, 0)
    new = patch(1.0, 1)  # half of it overlaps the old patch, half is new ground
    first = jaxgng.fit(old, seed=0, config=SMALL)
    return old, new, first


def test_continued_map_moves_to_the_new_cloud(maps):
    old, new, first = maps
    state, info = jaxgng.fit(new, seed=2, config=SMALL, init=first, return_info=True)
    check_invariants(state)
    assert int(info.epochs) >= 1 and int(info.nodes) == SMALL.max_nodes
    nodes, _ = jaxgng.export_graph(state)
    fresh, _ = jaxgng.export_graph(jaxgng.fit(new, seed=2, config=SMALL))
    qe_new = jaxgng.quantization_error(new, nodes)
    qe_fresh = jaxgng.quantization_error(new, fresh)
    # half of the cloud is new ground: one continued pass lags a fresh fit (1.11x measured with
    # the refresh step, 1.26x without), a second one catches up (1.03x; 1.05x without)
    assert qe_new <= 1.2 * qe_fresh
    again, _ = jaxgng.export_graph(jaxgng.fit(new, seed=3, config=SMALL, init=state))
    assert jaxgng.quantization_error(new, again) <= 1.08 * qe_fresh
    # the old map, not refitted, covers the new ground far worse than the continued one
    assert qe_new < 0.6 * jaxgng.quantization_error(new, jaxgng.export_graph(first)[0])
    # nodes left on the old-only ground (x < 0.9, no new point within 10 cm) faded away
    assert (nodes[:, 0] < 0.9).sum() <= 2


def test_continuing_is_seeded_and_compiles_nothing_new(maps):
    _, new, first = maps
    a = jaxgng.fit(new, seed=3, config=SMALL, init=first)
    # the fresh fit of the fixture compiled the programs of this size bucket: continuing uses
    # exactly those (the same partition, shuffle and phase programs), so it compiles nothing
    with jaxgng.count_compilations() as compiled:
        b = jaxgng.fit(new, seed=3, config=SMALL, init=first)
        c = jaxgng.fit(new, seed=4, config=SMALL, init=a)
    assert compiled.count == 0
    for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(leaf_a, leaf_b)
    assert not np.array_equal(np.asarray(c.weights), np.asarray(a.weights))


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_fit_batch_continues_each_camera_as_fit_does():
    # the shapes of gng/test_fitting.py's fit_batch test, so that a full run shares its programs
    clouds = [patch(0.5, 5, n=3000), patch(0.2, 6, n=3600), patch(0.8, 7, n=3300)]
    padded, valid = jaxgng.pad_clouds(clouds)
    starts = jaxgng.fit_batch(padded, valid, seeds=[0, 1, 2], config=SMALL)
    batch = jaxgng.fit_batch(padded, valid, seeds=[7, 8, 9], config=SMALL, init=starts)
    for c, seed in enumerate([7, 8, 9]):
        one = jaxgng.fit(clouds[c], seed=seed, config=SMALL, init=jaxgng.select(starts, c))
        np.testing.assert_array_equal(jaxgng.select(batch, c).weights, one.weights)
        np.testing.assert_array_equal(jaxgng.select(batch, c).edges, one.edges)


def test_bad_init_names_the_fix(maps):
    _, new, first = maps
    with pytest.raises(TypeError, match="GNGState"):
        jaxgng.fit(new, config=SMALL, init=jaxgng.export_graph(first))
    other = jaxgng.GNGConfig(max_nodes=72, n_starts=4, n_phases=3, chunk_size=128)
    with pytest.raises(ValueError, match="capacity 64 but config.max_nodes is 72"):
        jaxgng.fit(new, config=other, init=first)
    with pytest.raises(ValueError, match="6 features per node but the new cloud has 3"):
        jaxgng.fit(new[:, :3], config=SMALL, init=first)
    batched = jax.tree_util.tree_map(lambda a: np.stack([a, a]), first)
    with pytest.raises(ValueError, match="batch axis"):
        jaxgng.fit(new, config=SMALL, init=batched)
    padded, valid = jaxgng.pad_clouds([new, new, new])
    with pytest.raises(ValueError, match="holds 2 maps but the batch has 3"):
        jaxgng.fit_batch(padded, valid, config=SMALL, init=batched)
    with pytest.raises(ValueError, match="batch of 3 maps"):
        jaxgng.fit_batch(padded, valid, config=SMALL, init=first)
    empty = jaxgng.gng.state.empty_state(64, 6)
    with pytest.raises(ValueError, match="at least two"):
        jaxgng.fit(new, config=SMALL, init=empty)
    broken = dataclasses.replace(first, weights=first.weights.at[0, 0].set(np.nan))
    with pytest.raises(ValueError, match="NaN"):
        jaxgng.fit(new, config=SMALL, init=broken)
    with pytest.raises(ValueError, match="init.edges"):
        jaxgng.fit(new, config=SMALL, init=dataclasses.replace(first, edges=first.edges[:8]))


def grid_map(xs, ys, capacity):
    """A map with nodes on the grid xs x ys (z = 0), 4-neighbour edges, in a capacity-M state."""
    nodes = np.array([(x, y, 0.0) for x in xs for y in ys], np.float32)
    n = len(nodes)
    edges = np.zeros((capacity, capacity), bool)
    for i in range(n):
        for j in range(n):
            if i != j and np.isclose(np.abs(nodes[i] - nodes[j]).sum(), 0.1):
                edges[i, j] = True
    weights = np.zeros((capacity, 3), np.float32)
    weights[:n] = nodes
    return jaxgng.GNGState(
        weights=weights,
        error=np.ones(capacity, np.float32),
        active=np.arange(capacity) < n,
        edges=edges,
        fresh=np.zeros(capacity, bool),
    )


def test_init_with_poisoned_errors_or_origin_is_refused():
    state = grid_map(np.arange(8) * 0.1, np.arange(8) * 0.1, 64)
    cloud = patch(0.0, 0)[:, :3]
    for value in (3e38, -1.0):
        error = np.array(state.error)
        error[3] = value
        with pytest.raises(ValueError, match="node errors must lie in"):
            jaxgng.fit(cloud, config=SMALL, init=dataclasses.replace(state, error=error))
    for origin in (np.zeros(2, np.float32), np.array([np.inf, 0, 0], np.float32)):
        with pytest.raises(ValueError, match="init.origin"):
            jaxgng.fit(cloud, config=SMALL, init=dataclasses.replace(state, origin=origin))


def test_refresh_deletes_stale_nodes_and_seeds_uncovered_ground():
    # nodes every 10 cm on x, y in [0, 1]; the new cloud covers x in [0.5, 1.5]: the nodes of
    # x < 0.45 win no point, the points of x > 1.2 lie over 2 edge lengths from every node
    xs = np.round(np.arange(0.0, 1.01, 0.1), 2)
    state = grid_map(xs, xs, capacity=200)
    rng = np.random.default_rng(0)
    cloud = np.c_[rng.uniform([0.5, 0.0], [1.5, 1.0], (4000, 2)), np.zeros(4000)]
    cloud = cloud.astype(np.float32)
    new, info = refresh(state, cloud)
    check_invariants(new)
    old_nodes = np.asarray(state.weights)[: len(xs) ** 2]
    # refresh judges the map by an even sample of SAMPLE_PER_NODE points per node
    cloud = cloud[:: len(cloud) // (SAMPLE_PER_NODE * len(old_nodes))]
    nearest = np.argmin(((cloud[:, None, :] - old_nodes[None]) ** 2).sum(-1), axis=1)
    stale = np.setdiff1d(np.arange(len(old_nodes)), nearest)
    active = np.asarray(new.active)
    kept = np.setdiff1d(np.arange(len(old_nodes)), stale)
    assert info["deleted"] == len(stale) and active[kept].all()
    # the freed slots hold seeds now: no node is left where the stale ones were
    assert not (np.asarray(new.weights)[active, 0] < 0.45).any()
    assert active.sum() == len(kept) + info["seeded"]
    # every sampled point is now within 2 edge lengths (0.2 m) of a node, seeds on the new
    # ground only
    nodes = np.asarray(new.weights)[active]
    reach = np.sqrt(((cloud[:, None, :] - nodes[None]) ** 2).sum(-1)).min(axis=1)
    assert reach.max() <= SEED_SPACINGS * 0.1 + 1e-6
    seeds = np.asarray(new.weights)[np.asarray(new.fresh)]
    assert len(seeds) == info["seeded"] > 0 and (seeds[:, 0] > 1.2).all()
    # every node keeps an edge, and the same inputs give the same map
    edges = np.asarray(new.edges)
    assert edges[active].any(axis=1).all()
    again, _ = refresh(state, cloud)
    for a, b in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(again)):
        np.testing.assert_array_equal(a, b)


def test_refresh_stops_seeding_when_the_map_is_full():
    xs = np.round(np.arange(0.0, 1.01, 0.1), 2)
    state = grid_map(xs, xs, capacity=len(xs) ** 2 + 3)
    cloud = np.c_[np.random.default_rng(1).uniform(0, [2, 1], (8000, 2)), np.zeros(8000)]
    new, info = refresh(state, cloud.astype(np.float32))
    # the cloud covers the grid and twice as much new ground: the 3 free slots and those of
    # any node that wins no sampled point get seeds, and then the map is full
    assert info["seeded"] == 3 + info["deleted"] and np.asarray(new.active).all()
    nodes = np.asarray(state.weights)[: len(xs) ** 2]
    sample = cloud[:: len(cloud) // (SAMPLE_PER_NODE * len(nodes))]
    winners = np.unique(np.argmin(((sample[:, None, :] - nodes[None]) ** 2).sum(-1), axis=1))
    assert info["deleted"] == len(nodes) - len(winners)
    check_invariants(new)


def test_continued_phases():
    assert continued_phases(jaxgng.GNGConfig()) == [3, 4, 4, 5]
    assert continued_phases(jaxgng.GNGConfig(n_phases=4, n_starts=8)) == [1, 2, 2, 3]
    assert continued_phases(SMALL) == [1, 2]
    assert continued_phases(jaxgng.GNGConfig(n_phases=1, n_starts=2, max_nodes=8)) == [1]


def test_refresh_runs_on_a_thread_and_its_error_reaches_the_caller():
    from jaxgng.gng.fitting import _on_a_thread

    assert _on_a_thread(lambda a, b: a * b, 6, 7)() == 42

    def fails():
        raise ValueError("refresh failed")

    result = _on_a_thread(fails)
    with pytest.raises(ValueError, match="refresh failed"):
        result()
