"""jaxgng.gng.learning: learn, update and grow against the numpy reference, eq. 29's
deletion rate, the candidate search against the full one, vmap, and the slot bounds."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng._util.curves import spatial_order
from jaxgng.gng.batches import phase_span
from jaxgng.gng.learning import (
    SEARCH_CHUNK,
    grow,
    growth_count,
    learn,
    learn_rows,
    product_slots,
    search_candidates,
    update,
    update_linked,
)
from tests.helpers import SMALL, check_invariants, cloud, random_state
from tests.reference import grow_reference, learn_reference, update_reference


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("node_error", ["squared", "distance"])
@pytest.mark.parametrize("candidates", [0, 8])
def test_learn_matches_reference(seed, node_error, candidates):
    state, batch, valid = random_state(seed)
    cfg = dataclasses.replace(
        SMALL, max_nodes=32, chunk_size=64, node_error=node_error, candidates=candidates
    )
    got = jax.jit(learn, static_argnames="cfg")(state, batch, valid, cfg=cfg)
    want = learn_reference(
        np.asarray(state.weights),
        np.asarray(state.active),
        np.asarray(state.edges),
        batch,
        valid,
        cfg,
        node_error=node_error,
    )
    for name in ("delta_winner", "delta_neighbour", "count_winner", "count_neighbour", "error"):
        np.testing.assert_allclose(
            getattr(got, name), want[name], rtol=2e-5, atol=2e-5, err_msg=name
        )
    np.testing.assert_array_equal(got.pair_edges, want["pair_edges"])
    np.testing.assert_array_equal(got.linked, want["pair_edges"].any(axis=1))


def _state_on(rng, active: np.ndarray, edge_probability: float) -> jaxgng.GNGState:
    """A map with random weights on the ``active`` nodes and random edges among them."""
    m = len(active)
    weights = np.where(active[:, None], rng.uniform(0, 1, (m, 6)), 0).astype(np.float32)
    upper = np.triu(rng.uniform(size=(m, m)) < edge_probability, 1)
    edges = (upper | upper.T) & active[:, None] & active[None, :]
    return jaxgng.GNGState(
        weights=jnp.asarray(weights),
        error=jnp.asarray(active, jnp.float32),
        active=jnp.asarray(active),
        edges=jnp.asarray(edges),
        fresh=jnp.zeros(m, bool),
    )


def _assert_same_accumulators(got, want) -> None:
    """Every accumulator of ``got`` equals ``want``'s, bit for bit."""
    for name in ("delta_winner", "delta_neighbour", "count_winner", "count_neighbour", "error"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    np.testing.assert_array_equal(got.pair_edges, want.pair_edges)


@pytest.mark.parametrize("candidates", [0, 128])
def test_learn_within_a_slot_bound_equals_all_slots(candidates):
    """``slots`` searches and sums over the first slots only (the neighbour product too): with
    every node below the bound, the accumulators are those of all M slots, bit for bit."""
    rng = np.random.default_rng(9)
    m, n_active, bound = 2000, 400, 512
    active = np.zeros(m, bool)
    active[rng.choice(bound, n_active, replace=False)] = True  # every node below the bound
    state = _state_on(rng, active, edge_probability=0.02)
    batch = rng.uniform(0, 1, (5000, 6)).astype(np.float32)
    valid = rng.uniform(size=5000) < 0.95
    cfg = dataclasses.replace(SMALL, max_nodes=m, candidates=candidates)
    run = jax.jit(learn, static_argnames=("cfg", "slots"))
    bounded = run(state, batch, valid, cfg=cfg, slots=bound)
    full = run(state, batch, valid, cfg=cfg)
    assert float(jnp.sum(full.count_neighbour)) > 0  # the neighbour sums are exercised
    _assert_same_accumulators(bounded, full)


@pytest.mark.parametrize("bound", [130, 512, 513, 2000])
def test_learn_rows_bounded_product_equals_all_slots(bound):
    """A traced ``bound`` picks the neighbour product's size (``product_slots``: 512 or 2000)
    inside one compiled learning: with nodes up to slot ``bound - 1`` (513: one node past the
    small product, so picking it would drop that node's edges), the accumulators are those of
    all M slots, bit for bit."""
    rng = np.random.default_rng(bound)
    m = 2000
    active = np.zeros(m, bool)
    active[rng.choice(bound - 1, min(bound - 1, 300), replace=False)] = True
    active[bound - 1] = True
    state = _state_on(rng, active, edge_probability=0.05)
    points = jnp.asarray(rng.uniform(0, 1, (3000, 6)).astype(np.float32))
    rows = jnp.arange(3000, dtype=jnp.int32)
    cfg = dataclasses.replace(SMALL, max_nodes=m, candidates=64)
    assert product_slots(cfg) == (512, 2000)
    run = jax.jit(learn_rows, static_argnames="cfg")
    full = run(state, points, rows, 0, 3000, cfg=cfg)
    bounded = run(state, points, rows, 0, 3000, cfg=cfg, bound=jnp.int32(bound))
    assert float(full.count_neighbour[bound - 1]) > 0  # the last node's neighbour sums count
    _assert_same_accumulators(bounded, full)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("prune", [False, True])
@pytest.mark.parametrize("spare", [False, True])
def test_update_matches_reference(seed, prune, spare):
    state, batch, valid = random_state(seed)
    cfg = dataclasses.replace(
        SMALL, max_nodes=32, prune_probability=1.0 if prune else 0.0, spare_new_nodes=spare
    )
    acc = learn(state, batch, valid, cfg)
    got = jax.jit(update, static_argnames="cfg")(state, acc, jax.random.key(seed), cfg=cfg)
    acc_np = {k: np.asarray(v, np.float64) for k, v in dataclasses.asdict(acc).items()}
    acc_np["pair_edges"] = np.asarray(acc.pair_edges)
    w, e, active, c = update_reference(
        *(
            np.asarray(x)
            for x in (state.weights, state.error, state.active, state.edges, state.fresh)
        ),
        acc_np,
        prune,
        cfg,
        spare_new=spare,
        isolated_after_prune=True,  # jaxgng's departure: never an isolated node
    )
    np.testing.assert_array_equal(got.active, active)
    np.testing.assert_array_equal(got.edges, c)
    np.testing.assert_allclose(got.weights, w, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got.error, e, rtol=1e-5, atol=1e-6)
    assert not np.asarray(got.fresh).any()
    check_invariants(got)
    # the nodes update_linked says have an edge, which grow then takes instead of reducing
    # the edges itself: the same set, and the same growth
    mapped, linked = jax.jit(update_linked, static_argnames="cfg")(
        state, acc, jnp.asarray(prune), cfg=cfg
    )
    np.testing.assert_array_equal(linked, np.asarray(mapped.edges).any(axis=1))
    jax.tree.map(np.testing.assert_array_equal, grow(mapped, cfg, linked), grow(mapped, cfg))


@pytest.mark.parametrize("seed", range(4))
def test_grow_matches_reference(seed):
    state = _growable(seed, 48, 30)
    act = np.flatnonzero(np.asarray(state.active))
    cfg = dataclasses.replace(SMALL, max_nodes=48)
    got = jax.jit(grow, static_argnames="cfg")(state, cfg=cfg)
    w, e, active, c, fresh = grow_reference(
        *(np.asarray(x) for x in (state.weights, state.error, state.active, state.edges)), cfg
    )
    assert int(growth_count(state, cfg)) == int(
        np.sum(np.asarray(state.error)[act] > np.percentile(np.asarray(state.error)[act], 85))
    )
    np.testing.assert_array_equal(got.active, active)
    np.testing.assert_array_equal(got.edges, c)
    np.testing.assert_array_equal(got.fresh, fresh)
    np.testing.assert_allclose(got.weights, w, rtol=1e-6)
    np.testing.assert_allclose(got.error, e, rtol=1e-6)
    check_invariants(got)


def _growable(seed, m, n_active, levels=None):
    """A random state whose active nodes all have an edge (growth needs every candidate to have
    one); ``levels`` quantises the errors to that many values, so that many are equal (the
    rule's ties)."""
    state, _, _ = random_state(seed, m=m, n_active=n_active)
    edges = np.asarray(state.edges).copy()
    act = np.flatnonzero(np.asarray(state.active))
    for a, b in zip(act[:-1], act[1:]):
        if not edges[a].any():
            edges[a, b] = edges[b, a] = True
    error = np.asarray(state.error)
    if levels is not None:
        error = (np.ceil(error * levels / 2) * (2 / levels)).astype(np.float32)
    return dataclasses.replace(
        state,
        edges=jnp.asarray(edges),
        error=jnp.asarray(np.where(np.asarray(state.active), error, 0).astype(np.float32)),
        fresh=jnp.zeros_like(state.fresh),
    )


@pytest.mark.parametrize("window", [1, 2, 3, 8, 64])
@pytest.mark.parametrize(("seed", "levels"), [(0, None), (1, None), (2, 4), (3, 2), (4, 3)])
def test_grow_in_rounds_is_the_one_at_a_time_rule_bit_for_bit(window, seed, levels):
    # the rounds take several insertions at once only where the rule's next picks can be told
    # in advance; a float32 numpy loop of the rule is the reference, exactly, for any window,
    # with ties in the errors (levels: 2 leaves two values) and a network that fills up
    m = 64
    state = _growable(seed, m, 40, levels)
    cfg = dataclasses.replace(SMALL, max_nodes=m, growth_percentile=30.0)
    got = jax.jit(grow, static_argnames=("cfg", "window"))(state, cfg=cfg, window=window)
    w, e, active, c, fresh = grow_reference(
        *(np.asarray(x) for x in (state.weights, state.error, state.active, state.edges)),
        cfg,
        dtype=np.float32,
    )
    assert int(active.sum()) > 40
    np.testing.assert_array_equal(got.active, active)
    np.testing.assert_array_equal(got.edges, c)
    np.testing.assert_array_equal(got.fresh, fresh)
    np.testing.assert_array_equal(got.weights, w)
    np.testing.assert_array_equal(got.error, e)
    check_invariants(got)


def test_grow_of_a_fitted_map_in_rounds_equals_one_at_a_time():
    # a real map (its errors and edges as the learning leaves them), half of it freed: the
    # default window against one insertion per round, bit for bit
    fitted = jaxgng.fit(cloud(2, n=4000), config=dataclasses.replace(SMALL, max_nodes=96), seed=0)
    keep = jnp.arange(96) < 48
    state = dataclasses.replace(
        fitted,
        active=fitted.active & keep,
        edges=fitted.edges & keep[:, None] & keep[None, :],
        error=jnp.where(keep, fitted.error + jnp.arange(96, dtype=jnp.float32) * 1e-3, 0.0),
    )
    linked = jnp.any(state.edges, axis=1)
    state = dataclasses.replace(state, active=state.active & linked)
    cfg = dataclasses.replace(SMALL, max_nodes=96)
    one = grow(state, cfg, window=1)
    assert int(one.n_active()) > int(state.n_active())
    jax.tree.map(np.testing.assert_array_equal, grow(state, cfg), one)


@pytest.mark.parametrize("seed", range(3))
def test_order_statistics_equal_a_sort(seed):
    from jaxgng.gng.learning import _order_statistics

    rng = np.random.default_rng(seed)
    values = rng.choice([0.0, 1e-30, 0.5, 0.5, 2.0, 3e38], 50) * rng.uniform(0.5, 1, 50)
    values = np.where(rng.uniform(size=50) < 0.3, 0.5, values).astype(np.float32)
    include = rng.uniform(size=50) < 0.7
    ranks = np.arange(-0, 52)  # past the end: +inf, as a sort with the rest as +inf reads
    got = _order_statistics(jnp.asarray(values), jnp.asarray(include), jnp.asarray(ranks))
    want = np.concatenate([np.sort(values[include]), np.full(60, np.inf, np.float32)])[ranks]
    np.testing.assert_array_equal(got, want)
    none = _order_statistics(jnp.asarray(values), jnp.zeros(50, bool), jnp.asarray([0, 1]))
    np.testing.assert_array_equal(none, [np.inf, np.inf])


def test_grow_stops_at_capacity():
    state, _, _ = random_state(0, m=24, n_active=22)
    edges = np.asarray(state.edges) | np.eye(24, k=1, dtype=bool) | np.eye(24, k=-1, dtype=bool)
    act = np.asarray(state.active)
    state = dataclasses.replace(
        state,
        edges=jnp.asarray(edges & act[:, None] & act[None, :]),
        error=jnp.where(state.active, jnp.linspace(0, 1, 24), 0.0),
    )
    cfg = dataclasses.replace(SMALL, max_nodes=24, growth_percentile=10.0)
    got = grow(state, cfg)
    assert int(got.n_active()) == 24
    check_invariants(got)


def test_vmap_of_grow_equals_loop():
    # under vmap (accelerators) the rounds' loop runs until every map is done; a map that
    # needs fewer rounds, or none (levels=1: no error above the percentile), must not change
    states = [_growable(seed, 64, 40, levels) for seed, levels in [(0, None), (3, 2), (5, 1)]]
    cfg = dataclasses.replace(SMALL, max_nodes=64, growth_percentile=30.0)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    got = jax.jit(jax.vmap(functools.partial(grow, cfg=cfg)))(stacked)
    for c, state in enumerate(states):
        want = grow(state, cfg)
        jax.tree.map(lambda a, b, c=c: np.testing.assert_array_equal(a[c], b), got, want)
    assert int(got.n_active()[2]) == 40  # the map with nothing to grow


def test_vmap_of_learn_equals_loop():
    states, batches, valids = zip(*(random_state(s) for s in range(3)))
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    cfg = dataclasses.replace(SMALL, max_nodes=32, chunk_size=64)
    got = jax.vmap(functools.partial(learn, cfg=cfg))(
        stacked, jnp.asarray(np.stack(batches)), jnp.asarray(np.stack(valids))
    )
    for i in range(3):
        want = learn(states[i], batches[i], valids[i], cfg)
        np.testing.assert_allclose(got.delta_winner[i], want.delta_winner, rtol=1e-6)
        np.testing.assert_array_equal(got.pair_edges[i], want.pair_edges)


@pytest.mark.parametrize("candidates", [96, 128])
def test_learn_with_candidates_equals_full_search_on_a_real_frame(data_dir, candidates):
    from jaxgng.baselines import voxel_downsample
    from jaxgng.io import read_cloud

    cloud = read_cloud(data_dir / "clouds/7scenes_redkitchen/frame-000999.ply")
    nodes = voxel_downsample(cloud, 0.06)[:2000]  # about 2000 nodes spread like a map's
    m = 2000
    weights = np.zeros((m, 6), np.float32)
    weights[: len(nodes)] = nodes
    weights[len(nodes) - 20 : len(nodes)] = weights[:20]  # exact ties between far-apart slots
    active = np.arange(m) < len(nodes)
    rng = np.random.default_rng(0)
    edges = np.zeros((m, m), bool)
    pairs = rng.integers(0, len(nodes), (3000, 2))
    edges[pairs[:, 0], pairs[:, 1]] = edges[pairs[:, 1], pairs[:, 0]] = True
    np.fill_diagonal(edges, False)
    state = jaxgng.GNGState(
        weights=jnp.asarray(weights),
        error=jnp.zeros(m),
        active=jnp.asarray(active),
        edges=jnp.asarray(edges),
        fresh=jnp.zeros(m, bool),
    )
    batch = jnp.asarray(cloud[rng.choice(len(cloud), 32768, replace=False)])
    valid = jnp.ones(len(batch), bool)
    batch = batch[spatial_order(batch[:, :3], valid)]
    cfg = jaxgng.GNGConfig(candidates=candidates)
    fast = jax.jit(learn, static_argnames="cfg")(state, batch, valid, cfg=cfg)
    full = jax.jit(learn, static_argnames="cfg")(
        state, batch, valid, cfg=dataclasses.replace(cfg, candidates=0)
    )
    chunks = len(batch) // SEARCH_CHUNK
    assert int(fast.full_searches) < chunks // 2  # the proof works for most chunks ...
    assert int(full.full_searches) == len(batch) // cfg.chunk_size
    _assert_same_accumulators(fast, full)


def test_inactive_deletion_happens_in_one_update_of_ten():
    """Eq. 29 runs with probability 0.1: count it over 2000 independent updates."""
    rng = np.random.default_rng(0)
    m = 16
    weights = np.c_[rng.uniform(size=(m, 3)), np.zeros((m, 3))].astype(np.float32)
    edges = np.eye(m, k=1, dtype=bool) | np.eye(m, k=-1, dtype=bool)
    state = jaxgng.GNGState(
        weights=jnp.asarray(weights),
        error=jnp.zeros(m),
        active=jnp.ones(m, bool),
        edges=jnp.asarray(edges),
        fresh=jnp.zeros(m, bool),
    )
    cfg = jaxgng.GNGConfig(max_nodes=m, n_starts=2, n_phases=2)
    batch = jnp.asarray(np.repeat(weights[:8], 5, axis=0))  # nodes 8..15 win nothing
    acc = learn(state, batch, jnp.ones(len(batch), bool), cfg)
    keys = jax.random.split(jax.random.key(0), 2000)
    n_left = jax.jit(jax.vmap(lambda k: update(state, acc, k, cfg).n_active()))(keys)
    never = int(
        update(state, acc, keys[0], dataclasses.replace(cfg, prune_probability=0.0)).n_active()
    )
    always = int(
        update(state, acc, keys[0], dataclasses.replace(cfg, prune_probability=1.0)).n_active()
    )
    assert always < never
    assert set(np.unique(np.asarray(n_left)).tolist()) == {always, never}
    deleted = np.asarray(n_left) == always
    # Binomial(2000, 0.1): sd 0.0067, so +-0.025 is 3.7 sd.
    assert abs(deleted.mean() - 0.1) < 0.025, deleted.mean()


def test_slot_bounds_hold_during_a_fit():
    """Every node lies below the static slot bound its next winner search relies on."""
    from jaxgng.gng import fitting
    from jaxgng.gng.learning import slot_bounds

    cfg = jaxgng.GNGConfig(max_nodes=400, n_starts=10, n_phases=4, chunk_size=256)
    bounds = slot_bounds(cfg, block=1)  # the exact bounds, before rounding up to blocks
    assert bounds[0][0][0] == 2 * cfg.n_starts
    points = jnp.asarray(cloud(12, n=20000))
    key = jax.random.key(0)
    points, _, state, regions, per_region = fitting._start_jit(
        points, jnp.ones(20000, bool), key, cfg=cfg
    )

    @jax.jit
    def step(state, batch, valid, step_key):
        return grow(update(state, learn(state, batch, valid, cfg), step_key, cfg), cfg)

    for epoch, epoch_bounds in enumerate(bounds, start=1):
        rows, _ = fitting._epoch_inputs(regions, per_region, key, epoch, cfg)
        for phase in range(1, cfg.n_phases + 1):
            start, length = (int(v) for v in phase_span(jnp.int32(phase), per_region, cfg))
            batch = points[rows[start : start + length]]
            valid = jnp.ones(length, bool)
            for repeat in range(cfg.learnings_per_phase):
                highest = int(np.flatnonzero(np.asarray(state.active)).max())
                assert highest < epoch_bounds[phase - 1][repeat]
                state = step(state, batch, valid, jax.random.key(100 * epoch + repeat))


def test_search_candidates_default_by_cloud_and_map_size():
    # None picks by the cloud's rows per node and the map's size; an int is taken as given
    auto = jaxgng.GNGConfig()
    assert auto.candidates is None
    assert search_candidates(auto, 327_680, 2000) == 64  # a depth frame's bucket
    assert search_candidates(auto, 57_344, 2000) == 96  # a 1 cm voxel frame: 28 rows per node
    assert search_candidates(auto, 1_310_720, 8192) == 128  # a large map
    assert search_candidates(auto, 64_000, 2000) == 64  # 32 rows per node
    for given in (0, 8, 128, 4096):
        cfg = jaxgng.GNGConfig(candidates=given)
        assert search_candidates(cfg, 327_680, 2000) == given


def test_fit_with_the_default_candidates_equals_any_other_count():
    # the count only sets the speed: the default (None) and explicit counts give one map
    points = cloud(3, n=6000)
    base = dataclasses.replace(SMALL, max_nodes=48)
    maps = [
        jaxgng.fit(points, seed=1, config=dataclasses.replace(base, candidates=c))
        for c in (None, 16, 48, 0)
    ]
    for other in maps[1:]:
        jax.tree.map(np.testing.assert_array_equal, other, maps[0])
