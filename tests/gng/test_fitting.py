"""jaxgng.gng.fitting: fit and fit_batch end to end: invariants, coverage, seeds, one
compilation, batches equal to single fits, small clouds, bad inputs, a real frame."""

import dataclasses
import warnings

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from tests.helpers import SMALL, check_invariants, cloud
from tests.helpers import sheet_xyz as sheet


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


def test_sorts_on_the_host_give_the_maps_of_sorts_in_programs(monkeypatch):
    """On CPU a fit sorts between its programs with numpy (``sorting.sort_pairs``); elsewhere
    the same sorts run in programs. Both give the same map bit for bit, fresh and continued,
    one cloud and a batch."""
    from jaxgng._util import sorting

    points = cloud(4, n=3000)
    fresh = jaxgng.fit(points, seed=2, config=SMALL)
    continued = jaxgng.fit(cloud(5, n=3000), seed=3, config=SMALL, init=fresh)
    batch = jaxgng.fit_batch(
        *jaxgng.pad_clouds([points, cloud(6, n=2000)]), seeds=[2, 5], config=SMALL
    )
    on_host = []
    monkeypatch.setattr(sorting, "_on_host", lambda x: on_host.append(x) and False)
    chex.assert_trees_all_equal(jaxgng.fit(points, seed=2, config=SMALL), fresh)
    again = jaxgng.fit(cloud(5, n=3000), seed=3, config=SMALL, init=fresh)
    chex.assert_trees_all_equal(again, continued)
    chex.assert_trees_all_equal(
        jaxgng.fit_batch(
            *jaxgng.pad_clouds([points, cloud(6, n=2000)]), seeds=[2, 5], config=SMALL
        ),
        batch,
    )
    assert on_host  # the sorts asked, and went to the device path


def test_phase_traces_once():
    from jaxgng.gng import fitting as fit_module

    # One program for every phase of every epoch: phase and epoch are traced.
    traced = chex.assert_max_traces(fit_module._phase, n=1)
    jitted = jax.jit(traced, static_argnames=("cfg",))
    points = jnp.asarray(cloud(4, n=3072))
    points, _, state, regions, per_region = fit_module._start_jit(
        points, jnp.ones(3072, bool), jax.random.key(0), cfg=SMALL
    )
    # Epochs 1, 2 and 3 pick other slot bounds, but the epoch is traced: no retrace.
    for epoch in (1, 2, 3):
        rows, prune = fit_module._epoch_inputs(regions, per_region, jax.random.key(0), epoch, SMALL)
        for phase in range(1, SMALL.n_phases + 1):
            state = jitted(state, points, rows, per_region, prune, epoch, phase, SMALL)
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


@pytest.mark.xdist_group("default_fit_50k")  # the registration tests' program (their file)
def test_fit_real_frame(data_dir):
    from jaxgng.io import read_cloud

    points = read_cloud(data_dir / "clouds/7scenes_redkitchen/frame-000999.ply")
    # 50,000 of its points keep the test quick (the benchmark runs the full frame) and fit the
    # shape that tests/registration/test_pipeline.py's maps compile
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


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_small_cloud_reaches_max_nodes():
    """10 points per node, 64 groups: the first phases hold fewer points than nodes."""
    points = sheet(0, 2000)
    cfg = jaxgng.GNGConfig(max_nodes=200, n_starts=5, n_phases=6, chunk_size=128)
    paper = dataclasses.replace(cfg, min_batch_ratio=0.0)
    with pytest.warns(UserWarning, match="of max_nodes=200"):
        _, short = jaxgng.fit(points, seed=2, config=paper, return_info=True)
    # eq. 26-27 on a 31-point batch cut it back (7 of seeds 0-7 stop short, at 26-177 nodes)
    assert not bool(short.reached_capacity)
    for seed in (1, 2):
        state, info = jaxgng.fit(points, seed=seed, config=cfg, return_info=True)
        assert bool(info.reached_capacity) and int(state.n_active()) == 200


@pytest.mark.parametrize("epoch", [1, 3, 9])
def test_randoms_are_the_draws_each_program_made_itself(epoch):
    """``_randoms`` draws in one small program what the initialisation, the shuffle and each
    update drew from the key themselves (a threefry call site per draw): the same bits."""
    from jaxgng.gng import fitting

    cfg = jaxgng.GNGConfig(n_starts=7, n_phases=5, learnings_per_phase=3, prune_probability=0.4)
    key = jax.random.key(21)
    salts, words, prune = fitting._randoms_jit(key, epoch, cfg=cfg)
    init_key, _ = jax.random.split(key)
    for t in range(7):
        assert salts[t] == jax.random.bits(jax.random.fold_in(init_key, t), (), jnp.uint32)
    shuffle_key, update_key = fitting._epoch_keys(key, epoch)
    np.testing.assert_array_equal(words, jax.random.bits(shuffle_key, (7, 4), jnp.uint32))
    assert prune.shape == (5, 3) and prune.dtype == bool
    for phase in range(1, 6):
        for repeat in range(3):
            step_key = jax.random.fold_in(update_key, phase * 3 + repeat)
            assert bool(prune[phase - 1, repeat]) == bool(jax.random.uniform(step_key) < 0.4)
    assert 0 < int(np.sum(prune)) < 15  # some updates delete, some do not
    # numpy's draws (what a fit uses for threefry keys): the program's, bit for bit, for one
    # key and for a batch
    for got, want in zip(fitting._randoms_on_host(key, epoch, cfg), (salts, words, prune)):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    keys = jnp.stack([jax.random.key(s) for s in (21, 0, 2**32 - 1)])
    batch = fitting._randoms_batch(keys, epoch, cfg=cfg)
    for got, want in zip(fitting._randoms_on_host(keys, epoch, cfg), batch):
        np.testing.assert_array_equal(got, want)


def test_keys_numpy_cannot_draw_with_go_to_the_program():
    """An rbg key, or threefry without JAX's partitionable derivation, is drawn by the
    ``_randoms`` program (``threefry.usable`` is False): the fit runs and repeats itself."""
    from jaxgng.gng import fitting

    points = cloud(7, n=2000)
    key = jax.random.key(3, impl="rbg")
    chex.assert_trees_all_equal(
        jaxgng.fit(points, key=key, config=SMALL), jaxgng.fit(points, key=key, config=SMALL)
    )
    flag = jax.config.jax_threefry_partitionable
    jax.config.update("jax_threefry_partitionable", not flag)
    try:
        key = jax.random.key(4)
        drawn = fitting._draws(fitting._SINGLE, key, 1, SMALL)
        chex.assert_trees_all_equal(drawn, fitting._randoms_jit(key, 1, cfg=SMALL))
    finally:
        jax.config.update("jax_threefry_partitionable", flag)


def test_a_batch_too_small_for_the_map_is_not_learned():
    from jaxgng.gng import fitting

    points = jnp.asarray(sheet(4, 3200))
    # 10 initial nodes; phase 1 holds 5 * 10 = 50 points, fewer than 6 per node.
    cfg = jaxgng.GNGConfig(
        max_nodes=200, n_starts=5, n_phases=6, chunk_size=128, min_batch_ratio=6.0
    )
    key = jax.random.key(0)
    points, _, state, regions, per_region = fitting._start_jit(
        points, jnp.ones(3200, bool), key, cfg=cfg
    )
    rows, prune = fitting._epoch_inputs(regions, per_region, key, 1, cfg)
    after = fitting._phase_jit(state, points, rows, per_region, prune, 1, phase=1, cfg=cfg)
    for a, b in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(a, b)
    learned = fitting._phase_jit(
        state,
        points,
        rows,
        per_region,
        prune,
        1,
        phase=1,
        cfg=dataclasses.replace(cfg, min_batch_ratio=0.0),
    )
    assert not np.array_equal(np.asarray(learned.weights), np.asarray(state.weights))
