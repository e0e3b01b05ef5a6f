"""Fast MS-DBL-GNG core: each step against a numpy reference, invariants, seeds, jit, vmap."""

import dataclasses
import functools
import warnings

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import grow_reference, learn_reference, update_reference

import jaxgng
from jaxgng.gng.batches import (
    phase_batch,
    phase_groups,
    phase_rows,
    phase_span,
    shuffle_regions,
    sort_by_key,
)
from jaxgng.gng.initialise import initialise, smallest_k_mask
from jaxgng.gng.learning import grow, growth_count, learn, update

SMALL = jaxgng.GNGConfig(max_nodes=64, n_starts=4, n_phases=3, chunk_size=128)


def random_state(seed, m=32, n_active=20, f=6):
    rng = np.random.default_rng(seed)
    active = np.zeros(m, bool)
    active[rng.choice(m, n_active, replace=False)] = True
    weights = np.where(active[:, None], rng.uniform(0, 1, (m, f)), 0).astype(np.float32)
    upper = np.triu(rng.uniform(size=(m, m)) < 0.15, 1)
    edges = (upper | upper.T) & active[:, None] & active[None, :]
    error = np.where(active, rng.uniform(0, 2, m), 0).astype(np.float32)
    fresh = active & (rng.uniform(size=m) < 0.2)
    state = jaxgng.GNGState(
        weights=jnp.asarray(weights),
        error=jnp.asarray(error),
        active=jnp.asarray(active),
        edges=jnp.asarray(edges),
        fresh=jnp.asarray(fresh),
    )
    batch = rng.uniform(0, 1, (300, f)).astype(np.float32)
    valid = rng.uniform(size=300) < 0.9
    return state, batch, valid


def check_invariants(state):
    edges, active = np.asarray(state.edges), np.asarray(state.active)
    assert np.array_equal(edges, edges.T), "edges not symmetric"
    assert not edges.diagonal().any(), "self loop"
    assert not edges[~active].any(), "edge touches a free slot"
    assert active.sum() <= active.shape[-1]
    assert np.isfinite(np.asarray(state.weights)).all()
    assert np.isfinite(np.asarray(state.error)).all()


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


@pytest.mark.parametrize("seed", range(4))
def test_grow_matches_reference(seed):
    state, _, _ = random_state(seed, m=48, n_active=30)
    # growth needs every candidate to have an edge somewhere; give isolated nodes one
    edges = np.asarray(state.edges).copy()
    act = np.flatnonzero(np.asarray(state.active))
    for a, b in zip(act[:-1], act[1:]):
        if not edges[a].any():
            edges[a, b] = edges[b, a] = True
    state = dataclasses.replace(state, edges=jnp.asarray(edges), fresh=jnp.zeros_like(state.fresh))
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


def test_an_origin_is_a_leaf_only_when_set_and_passes_through_jit_and_vmap():
    """GNGState.origin (a cloud far from the origin): None leaves the pytree of earlier versions
    (five leaves, the same programs); set, it rides through jit and vmap untouched."""
    state, _, _ = random_state(0, m=24, n_active=22)
    edges = np.asarray(state.edges) | np.eye(24, k=1, dtype=bool) | np.eye(24, k=-1, dtype=bool)
    act = np.asarray(state.active)
    state = dataclasses.replace(state, edges=jnp.asarray(edges & act[:, None] & act[None, :]))
    assert state.origin is None and len(jax.tree_util.tree_leaves(state)) == 5
    origin = jnp.asarray([5e5, 4.5e6, 100.0], jnp.float32)
    far = dataclasses.replace(state, origin=origin)
    cfg = dataclasses.replace(SMALL, max_nodes=24, growth_percentile=10.0)
    grow_jit = jax.jit(grow, static_argnames="cfg")
    grown, plain = grow_jit(far, cfg=cfg), grow_jit(state, cfg=cfg)
    np.testing.assert_array_equal(grown.origin, origin)
    np.testing.assert_array_equal(grown.weights, plain.weights)
    both = jax.vmap(functools.partial(grow, cfg=cfg))(
        jax.tree.map(lambda a: jnp.stack([a, a]), far)
    )
    np.testing.assert_array_equal(jaxgng.select(both, 1).origin, origin)
    nodes, near = jaxgng.export_graph(grown)[0], jaxgng.export_graph(plain)[0]
    assert nodes.dtype == np.float64 and near.dtype == np.float32
    np.testing.assert_array_equal(nodes[:, :3] - np.asarray(origin, np.float64), near[:, :3])


def test_smallest_k_mask_exact_with_ties():
    rng = np.random.default_rng(0)
    dist = rng.integers(0, 20, 1000).astype(np.float32)  # many ties
    dist[rng.uniform(size=1000) < 0.1] = np.inf
    for k in (0, 1, 7, 50, 333, int(np.isfinite(dist).sum())):
        got = np.asarray(smallest_k_mask(jnp.asarray(dist), k))
        want = np.zeros(1000, bool)
        want[np.argsort(dist, kind="stable")[:k]] = True
        np.testing.assert_array_equal(got, want, err_msg=f"k={k}")


@pytest.mark.parametrize("seed", range(3))
def test_smallest_k_mask_on_smooth_and_clumped_distances(seed):
    rng = np.random.default_rng(seed)
    dist = np.concatenate(
        [rng.exponential(size=20000), rng.normal(5, 1e-3, 5000) ** 2, np.full(300, 2.0)]
    ).astype(np.float32)
    rng.shuffle(dist)
    for k in rng.integers(0, len(dist), 6).tolist() + [1, len(dist)]:
        got = np.asarray(jax.jit(smallest_k_mask)(jnp.asarray(dist), k))
        want = np.zeros(len(dist), bool)
        want[np.argsort(dist, kind="stable")[:k]] = True
        np.testing.assert_array_equal(got, want, err_msg=f"k={k}")


def test_smallest_k_masks_share_one_histogram_and_match_a_sort():
    """Several k over one array (equal high-bit bins included) each get the stable sort's k."""
    from jaxgng.gng.initialise import smallest_k_masks

    rng = np.random.default_rng(5)
    dist = np.concatenate([rng.exponential(size=30_000), np.full(500, 0.25)]).astype(np.float32)
    dist[rng.uniform(size=len(dist)) < 0.2] = np.inf
    finite = int(np.isfinite(dist).sum())
    ranked = np.argsort(dist, kind="stable")
    for ks in ([600, finite - 600], [9000, 9001], [0, finite], [finite // 2, finite // 2]):
        got = jax.jit(smallest_k_masks)(jnp.asarray(dist), [jnp.int32(k) for k in ks])
        for k, mask in zip(ks, got):
            want = np.zeros(len(dist), bool)
            want[ranked[:k]] = True
            np.testing.assert_array_equal(np.asarray(mask), want, err_msg=f"k={k} of {ks}")


def test_initialise_regions_and_pairs():
    rng = np.random.default_rng(1)
    points = rng.uniform(0, 1, (2003, 3)).astype(np.float32)
    cfg = SMALL
    state, labels, per_region = initialise(
        jnp.asarray(points), jnp.ones(2003, bool), jax.random.key(0), cfg
    )
    labels = np.asarray(labels)
    assert int(per_region) == 2003 // cfg.n_starts
    counts = np.bincount(labels, minlength=cfg.n_starts + 1)
    np.testing.assert_array_equal(counts[:-1], 2003 // cfg.n_starts)
    w = np.asarray(state.weights)
    assert int(state.n_active()) == 2 * cfg.n_starts
    for t in range(cfg.n_starts):
        start, partner = w[2 * t], w[2 * t + 1]
        own = points[labels == t]
        d_own = np.linalg.norm(own - start, axis=1)
        # the region is the nearest points of those left when start t was placed
        left = points[labels >= t]
        d_left = np.sort(np.linalg.norm(left - start, axis=1))
        np.testing.assert_allclose(np.sort(d_own), d_left[: len(own)], rtol=1e-6)
        # its partner is the point of rank 2 (the paper's third closest)
        np.testing.assert_allclose(np.linalg.norm(partner - start), d_left[2], rtol=1e-5)
        assert bool(state.edges[2 * t, 2 * t + 1])


@pytest.mark.parametrize("seed, two_stages", [(0, False), (1, False), (0, True)])
def test_compacted_initialisation_is_the_plain_one_bit_for_bit(seed, two_stages, monkeypatch):
    """The large-cloud initialisation gathers the remaining rows half-way (and, if asked, a
    second time): same map, same regions."""
    from jaxgng.gng import initialise as initialise_module
    from jaxgng.gng.initialise import _left_bound, start_stages

    if two_stages:  # a compaction of compacted rows, which fit no longer runs but the code allows
        monkeypatch.setattr(initialise_module, "start_stages", lambda n_starts: [4, 9])
        jax.clear_caches()  # no trace of the one-stage version may serve this one
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(*[np.arange(30.0)] * 2, [0.0], indexing="ij"), -1)
    tied = np.repeat(grid.reshape(-1, 3), 18, axis=0)  # exact distance ties everywhere
    points = np.c_[tied, rng.uniform(0, 1, (len(tied), 3))].astype(np.float32)  # 16,200 rows
    valid = rng.uniform(size=len(points)) < 0.9  # padding rows among the points
    cfg = jaxgng.GNGConfig(max_nodes=64, n_starts=13, n_phases=3)
    args = (jnp.asarray(points), jnp.asarray(valid), jax.random.key(seed), cfg)
    run = jax.jit(initialise, static_argnames=("cfg", "compact_rows"))
    plain = run(*args, compact_rows=len(points) + 1)
    compacted = run(*args, compact_rows=0)
    chex.assert_trees_all_equal(compacted, plain)
    # the stages really shrank the arrays: fewer rows left than the cloud holds
    assert [_left_bound(len(points), t, 13) for t in start_stages(13)] == [9216]
    if two_stages:
        assert [_left_bound(len(points), t, 13) for t in (4, 9)] == [11264, 5120]


@pytest.mark.parametrize("largest_key", [9, 2**31 - 1])  # packed words, and the two-array sort
def test_sort_by_key_orders_by_key_then_value(largest_key):
    rng = np.random.default_rng(7)
    values = rng.permutation(5000).astype(np.int32)
    keys = rng.integers(0, 10, 5000).astype(np.uint32)
    got = np.asarray(sort_by_key(jnp.asarray(keys), jnp.asarray(values), largest_key))
    np.testing.assert_array_equal(got, values[np.lexsort((values, keys))])


@pytest.mark.parametrize("n_valid", [4099, 3500])
def test_phase_rows_hold_each_phase_batch_in_its_order(n_valid):
    """``phase_rows[phase_span(l)]`` is phase l's batch: ``phase_batch``'s points, in its order."""
    rng = np.random.default_rng(n_valid)
    points = rng.uniform(0, 1, (4099, 3)).astype(np.float32)
    valid = np.arange(4099) < n_valid  # padding rows at the end, as fit pads
    cfg = jaxgng.GNGConfig(max_nodes=64, n_starts=5, n_phases=4)
    _, labels, per_region = initialise(
        jnp.asarray(points), jnp.asarray(valid), jax.random.key(3), cfg
    )
    order = shuffle_regions(labels, per_region, jax.random.key(4), cfg.n_starts)
    rows = np.asarray(phase_rows(order, per_region, cfg))
    assert sorted(rows.tolist()) == list(range(4099))  # a permutation of the rows
    ends = []
    for phase in range(1, cfg.n_phases + 1):
        batch, ok = phase_batch(jnp.asarray(points), order, per_region, phase, cfg)
        start, length = (int(v) for v in phase_span(jnp.int32(phase), per_region, cfg))
        want = np.asarray(batch)[np.asarray(ok)]
        np.testing.assert_array_equal(points[rows[start : start + length]], want)
        ends.append((start, start + length))
    # the phases follow one another from row 0, group 1 of every region after them
    assert ends[0][0] == 0 and all(a[1] == b[0] for a, b in zip(ends, ends[1:]))


def test_phase_batches_are_disjoint_and_balanced():
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 1, (4099, 3)).astype(np.float32)
    cfg = SMALL
    _, labels, per_region = initialise(
        jnp.asarray(points), jnp.ones(4099, bool), jax.random.key(0), cfg
    )
    index = jnp.arange(4099, dtype=jnp.float32)
    tagged = jnp.concatenate([jnp.asarray(points), index[:, None]], axis=1)
    order = shuffle_regions(labels, per_region, jax.random.key(1), cfg.n_starts)
    seen = []
    group = int(per_region) // cfg.group_count
    for phase in range(1, cfg.n_phases + 1):
        batch, valid = phase_batch(tagged, order, per_region, phase, cfg)
        ids = np.asarray(batch[:, 3])[np.asarray(valid)].astype(int)
        assert len(ids) == cfg.n_starts * group * phase_groups(phase, cfg)[1]
        # balanced: the same number of points from every region
        counts = np.bincount(np.asarray(labels)[ids], minlength=cfg.n_starts)
        assert (counts == counts[0]).all()
        seen.append(ids)
    everything = np.concatenate(seen)
    assert len(np.unique(everything)) == len(everything), "phases overlap"
    assert everything.max() < 4099


def test_phase_reading_never_passes_the_data():
    cfg = jaxgng.GNGConfig()
    spans = [phase_groups(phase, cfg) for phase in range(1, 7)]
    assert spans == [(0, 1), (2, 2), (4, 4), (8, 8), (16, 16), (32, 32)]
    assert max(first + count for first, count in spans) == cfg.group_count


def cloud(seed=0, n=3000, colour=True):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, 2))
    xyz = np.c_[a, 0.2 * np.sin(2 * a[:, 0])]
    rgb = (xyz - xyz.min(0)) / np.ptp(xyz, 0)
    return np.c_[xyz, rgb].astype(np.float32) if colour else xyz.astype(np.float32)


def test_fit_small_cloud_invariants_and_coverage():
    points = cloud()
    state, info = jaxgng.fit(points, seed=0, config=SMALL, return_info=True)
    check_invariants(state)
    nodes, edges = jaxgng.export_graph(state)
    assert nodes.shape[1] == 6 and len(nodes) == int(info.nodes)
    assert len(nodes) >= 0.9 * SMALL.max_nodes
    assert edges.min() >= 0 and edges.max() < len(nodes) and (edges[:, 0] < edges[:, 1]).all()
    # 64 nodes over a 2 x 2 sheet: spacing about 0.25, so points are well within that
    assert jaxgng.quantization_error(points, nodes) < 0.12
    # colours are learned through the same deltas: nodes carry colours of nearby points
    assert np.all((nodes[:, 3:] > -0.05) & (nodes[:, 3:] < 1.05))


def test_same_seed_same_map_and_different_seed_differs():
    points = cloud(1)
    a = jaxgng.fit(points, seed=3, config=SMALL)
    b = jaxgng.fit(points, seed=3, config=SMALL)
    c = jaxgng.fit(points, seed=4, config=SMALL)
    for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(leaf_a, leaf_b)
    assert not np.array_equal(np.asarray(a.weights), np.asarray(c.weights))
    k = jaxgng.fit(points, key=jax.random.key(3), config=SMALL)
    np.testing.assert_array_equal(k.weights, a.weights)


def test_second_fit_of_same_size_compiles_nothing():
    points = cloud(2, n=3000)
    jaxgng.fit(points, seed=0, config=SMALL)
    compiled = []
    with jax.log_compiles(True):
        import logging

        handler = logging.Handler()
        handler.emit = lambda record: compiled.append(record.getMessage())
        logger = logging.getLogger("jax._src.dispatch")
        logger.addHandler(handler)
        try:
            jaxgng.fit(cloud(3, n=3000), seed=1, config=SMALL)
        finally:
            logger.removeHandler(handler)
    assert not [m for m in compiled if "Compiling" in m or "Finished XLA compilation" in m], (
        compiled
    )


def test_phase_traces_once():
    from jaxgng.gng import fitting as fit_module

    # One program for every phase of every epoch: phase and epoch are traced.
    traced = chex.assert_max_traces(fit_module._phase, n=1)
    jitted = jax.jit(traced, static_argnames=("cfg",))
    points = jnp.asarray(cloud(4, n=3072))
    points, _, state, labels, per_region = fit_module._start_jit(
        points, jnp.ones(3072, bool), jax.random.key(0), cfg=SMALL
    )
    # Epochs 1, 2 and 3 pick other slot bounds, but the epoch is traced: no retrace.
    for epoch in (1, 2, 3):
        rows = fit_module._shuffle_jit(labels, per_region, jax.random.key(0), epoch, cfg=SMALL)
        for phase in range(1, SMALL.n_phases + 1):
            state = jitted(state, points, rows, per_region, jax.random.key(0), epoch, phase, SMALL)
    chex.clear_trace_counter()


def test_fit_batch_equals_fitting_each_cloud_alone():
    clouds = [cloud(5, n=3000), cloud(6, n=3600), cloud(7, n=3300)]
    padded, valid = jaxgng.pad_clouds(clouds)
    batch = jaxgng.fit_batch(padded, valid, seeds=[10, 11, 12], config=SMALL)
    for c, points in enumerate(clouds):
        alone = jaxgng.fit(points, seed=10 + c, config=SMALL)
        mine = jaxgng.select(batch, c)
        check_invariants(mine)
        # On CPU each camera runs fit's own unbatched code (a lax.map): bit for bit.
        for a, b in zip(jax.tree_util.tree_leaves(mine), jax.tree_util.tree_leaves(alone)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("threads", [2, 1])
def test_fit_batch_progress_and_early_stops(monkeypatch, threads):
    # Camera 1 (100 points) runs all max_epochs short of max_nodes; the others stop when full.
    # On CPU each camera is fitted on its own thread (fitting._fit_each_camera); the events
    # are the batched loop's: event k once every camera reached it, a stopped camera's last
    # count repeated.
    monkeypatch.setattr(jaxgng.gng.fitting, "_cores", lambda: threads)
    clouds = [cloud(5, n=3000), cloud(8, n=100), cloud(6, n=3600)]
    padded, valid = jaxgng.pad_clouds(clouds)
    events = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # camera 1 stops short of max_nodes
        batch, info = jaxgng.fit_batch(
            padded, valid, seeds=[3, 4, 5], config=SMALL, progress=events.append, return_info=True
        )
        alone = [[] for _ in clouds]
        fits = [
            jaxgng.fit(points, seed=3 + c, config=SMALL, progress=alone[c].append, return_info=True)
            for c, points in enumerate(clouds)
        ]
    assert info.epochs.tolist() == [int(i.epochs) for _, i in fits]
    assert info.epochs[1] == SMALL.max_epochs and info.epochs[0] < SMALL.max_epochs
    want = []
    for k in range(max(map(len, alone))):
        first = next(a[k] for a in alone if len(a) > k)
        nodes = [(a[k] if len(a) > k else a[-1])["nodes"] for a in alone]
        want.append({**{n: v for n, v in first.items() if n != "nodes"}, "nodes": nodes})
    assert events == want
    for c, (state, _) in enumerate(fits):
        for a, b in zip(
            jax.tree_util.tree_leaves(jaxgng.select(batch, c)), jax.tree_util.tree_leaves(state)
        ):
            np.testing.assert_array_equal(a, b)


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_camera_map_does_not_depend_on_batch_mates():
    clouds = [cloud(8, n=3000), cloud(9, n=3400)]
    padded, valid = jaxgng.pad_clouds(clouds, length=3600)
    pair = jaxgng.fit_batch(padded, valid, seeds=[1, 2], config=SMALL)
    other = [cloud(8, n=3000), cloud(20, n=3600)]
    padded2, valid2 = jaxgng.pad_clouds(other, length=3600)
    pair2 = jaxgng.fit_batch(padded2, valid2, seeds=[1, 5], config=SMALL)
    np.testing.assert_array_equal(jaxgng.select(pair, 0).weights, jaxgng.select(pair2, 0).weights)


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


@pytest.mark.parametrize(
    "points",
    [
        np.zeros((5000, 3), np.float32),  # all identical
        np.c_[np.random.default_rng(0).uniform(size=(5000, 2)), np.zeros(5000)].astype(np.float32),
    ],
)  # planar
def test_degenerate_clouds_give_finite_maps(points):
    state = jaxgng.fit(points, seed=0, config=SMALL)
    check_invariants(state)
    assert int(state.n_active()) >= 2


@pytest.mark.parametrize(
    "points, error, match",
    [
        (np.zeros((5000,), np.float32), ValueError, r"\[D, 3\]"),
        (np.zeros((5000, 4), np.float32), ValueError, r"\[D, 3\] \(xyz\) or \[D, 6\]"),
        (np.zeros((5000, 3), np.int32), TypeError, "floats"),
        (np.zeros((10, 3), np.float32), ValueError, "at least"),
        (
            np.c_[np.zeros((5000, 3)), np.full((5000, 3), 255.0)].astype(np.float32),
            ValueError,
            "divide by 255",
        ),
        ("cloud.ply", TypeError, "numpy or jax array"),
    ],
)
def test_bad_inputs_are_named(points, error, match):
    with pytest.raises(error, match=match):
        jaxgng.fit(points, config=SMALL)


def test_nan_rows_dropped_with_warning():
    points = cloud(10, n=3000)
    points[::100, 1] = np.nan
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state = jaxgng.fit(points, config=SMALL)
    assert any("dropped 30 rows" in str(w.message) for w in caught)
    check_invariants(state)


def test_bad_config_and_keys():
    with pytest.raises(ValueError, match="max_nodes"):
        jaxgng.GNGConfig(max_nodes=0)
    with pytest.raises(ValueError, match="node_error"):
        jaxgng.GNGConfig(node_error="sqrt")
    with pytest.raises(TypeError, match="spare_new_nodes"):
        jaxgng.GNGConfig(spare_new_nodes=1)
    with pytest.raises(ValueError, match="min_batch_ratio"):
        jaxgng.GNGConfig(min_batch_ratio=-1.0)
    with pytest.raises(ValueError, match="candidates"):
        jaxgng.GNGConfig(candidates=-2)
    with pytest.raises(ValueError, match="percent"):
        jaxgng.GNGConfig(growth_percentile=0.85)
    with pytest.raises(ValueError, match=r"\[0, 2\*\*32\)"):
        jaxgng.fit(cloud(), seed=2**32 + 5, config=SMALL)
    with pytest.raises(ValueError, match=r"\[0, 2\*\*32\)"):
        jaxgng.fit(cloud(), seed=-1, config=SMALL)
    with pytest.raises(ValueError, match="seed or key"):
        jaxgng.fit(cloud(), seed=1, key=jax.random.key(1), config=SMALL)
    with pytest.raises(TypeError, match="GNGConfig"):
        jaxgng.fit(cloud(), config={"max_nodes": 10})
    with pytest.raises(ValueError, match="one int per camera"):
        jaxgng.fit_batch(cloud()[None], seeds=[1, 2], config=SMALL)


def test_quantization_error_matches_brute_force():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(5000, 3)).astype(np.float32)
    nodes = rng.normal(size=(77, 3)).astype(np.float32)
    want = np.mean(np.min(np.linalg.norm(points[:, None] - nodes[None], axis=2), axis=1))
    assert jaxgng.quantization_error(points, nodes) == pytest.approx(want, rel=1e-5)
    with pytest.raises(ValueError, match="empty"):
        jaxgng.quantization_error(points, nodes[:0])


def test_export_graph_rejects_batched_state():
    # the three clouds of test_fit_batch_equals_fitting_each_cloud_alone: its program
    padded, valid = jaxgng.pad_clouds([cloud(5, n=3000), cloud(6, n=3600), cloud(7, n=3300)])
    batch = jaxgng.fit_batch(padded, valid, seeds=[10, 11, 12], config=SMALL)
    with pytest.raises(ValueError, match="select"):
        jaxgng.export_graph(batch)


@pytest.mark.xdist_group("default_fit_50k")  # the registration tests' program (their file)
def test_fit_real_frame(data_dir):
    from jaxgng.io import read_cloud

    points = read_cloud(data_dir / "clouds/7scenes_redkitchen/frame-000999.ply")
    # 50,000 of its points keep the test quick (the benchmark runs the full frame) and fit the
    # shape that tests/test_registration.py's maps compile
    keep = np.sort(np.random.default_rng(0).choice(len(points), 50_000, replace=False))
    points = points[keep]
    state, info = jaxgng.fit(points, seed=0, return_info=True)
    nodes, _ = jaxgng.export_graph(state)
    assert 1900 <= len(nodes) <= 2000 and bool(info.reached_capacity)
    check_invariants(state)
    # A bound that random nodes would also meet proves nothing: compare with 2000 points
    # drawn from the cloud (about 2.5 cm here); the learned map measured about 1.8 cm.
    rng = np.random.default_rng(0)
    random_nodes = points[rng.choice(len(points), 2000, replace=False)]
    qe = jaxgng.quantization_error(points, nodes)
    assert qe < 0.8 * jaxgng.quantization_error(points, random_nodes)


def test_slot_bounds_hold_during_a_fit():
    """Every node lies below the static slot bound its next winner search relies on."""
    from jaxgng.gng import fitting
    from jaxgng.gng.learning import slot_bounds

    cfg = jaxgng.GNGConfig(max_nodes=400, n_starts=10, n_phases=4, chunk_size=256)
    bounds = slot_bounds(cfg, block=1)  # the exact bounds, before rounding up to blocks
    assert bounds[0][0][0] == 2 * cfg.n_starts
    points = jnp.asarray(cloud(12, n=20000))
    key = jax.random.key(0)
    points, _, state, labels, per_region = fitting._start_jit(
        points, jnp.ones(20000, bool), key, cfg=cfg
    )

    @jax.jit
    def step(state, batch, valid, step_key):
        return grow(update(state, learn(state, batch, valid, cfg), step_key, cfg), cfg)

    for epoch, epoch_bounds in enumerate(bounds, start=1):
        rows = fitting._shuffle_jit(labels, per_region, key, epoch, cfg=cfg)
        for phase in range(1, cfg.n_phases + 1):
            start, length = (int(v) for v in phase_span(jnp.int32(phase), per_region, cfg))
            batch = points[rows[start : start + length]]
            valid = jnp.ones(length, bool)
            for repeat in range(cfg.learnings_per_phase):
                highest = int(np.flatnonzero(np.asarray(state.active)).max())
                assert highest < epoch_bounds[phase - 1][repeat]
                state = step(state, batch, valid, jax.random.key(100 * epoch + repeat))
