"""jaxgng.gng.batches: the sort, the shuffle of the regions, and the phases' batches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng.gng.batches import (
    permute_regions,
    phase_batch,
    phase_groups,
    phase_rows,
    phase_span,
    region_order,
    region_words,
    shuffle_regions,
)
from jaxgng.gng.continuation import curve_regions
from jaxgng.gng.initialise import initialise
from tests.helpers import SMALL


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


def test_region_order_is_a_stable_sort_by_region_sorted_once_per_fit():
    """The order each epoch permutes: indices by region, index order inside a region (numpy's
    stable argsort); a fit sorts it once, and the shuffle of it is ``shuffle_regions``'s."""
    labels = np.random.default_rng(5).permutation(np.repeat(np.arange(6), [300] * 5 + [17]))
    labels = jnp.asarray(labels.astype(np.int32))
    order = np.asarray(region_order(labels, 5))
    np.testing.assert_array_equal(order, np.argsort(np.asarray(labels), kind="stable"))
    key = jax.random.key(2)
    np.testing.assert_array_equal(
        permute_regions(jnp.asarray(order), jnp.int32(300), region_words(key, 5)),
        shuffle_regions(labels, jnp.int32(300), key, 5),
    )
    # A continued fit's regions are runs of the sorted cloud: their order is the index order,
    # which fitting._order gives without sorting.
    valid = jnp.asarray(np.arange(2000) < 1703)
    runs, _ = curve_regions(valid, 5)
    np.testing.assert_array_equal(region_order(runs, 5), np.arange(2000))


@pytest.mark.parametrize("partitionable", [True, False])
def test_shuffle_of_a_padded_cloud_equals_the_cloud_alone(partitionable):
    """No random draw has the cloud's shape, so padding never changes the shuffle, whatever
    JAX's threefry mode."""
    # 4 regions of 240 points and 40 left over (label 4), in random order
    labels = np.random.default_rng(0).permutation(np.repeat(np.arange(5), [240] * 4 + [40]))
    labels = jnp.asarray(labels.astype(np.int32))
    padded = jnp.concatenate([labels, jnp.full(280, 4, jnp.int32)])
    key = jax.random.key(3)
    before = jax.config.jax_threefry_partitionable
    jax.config.update("jax_threefry_partitionable", partitionable)
    try:
        alone = np.asarray(shuffle_regions(labels, jnp.int32(240), key, 4))
        np.testing.assert_array_equal(shuffle_regions(padded, jnp.int32(240), key, 4)[:1000], alone)
    finally:
        jax.config.update("jax_threefry_partitionable", before)
    # Region by region, each a permutation of its own points, the leftovers last.
    np.testing.assert_array_equal(np.sort(alone), np.arange(1000))
    assert (np.diff(np.asarray(labels)[alone]) >= 0).all()


def test_region_permutation_is_a_permutation_and_depends_on_the_key():
    from jaxgng.gng.batches import region_permutation

    for n in (1, 2, 3, 255, 256, 257, 5000):
        values = jnp.arange(n, dtype=jnp.uint32)
        words = [
            jnp.broadcast_to(jax.random.bits(jax.random.key(s), (4,), jnp.uint32), (n, 4))
            for s in (0, 1)
        ]
        first, second = (np.asarray(region_permutation(values, jnp.int32(n), w)) for w in words)
        np.testing.assert_array_equal(np.sort(first), np.arange(n))
        if n >= 256:
            assert (first != second).mean() > 0.9
            # close to uniform: a value's image is spread over the range, not near itself
            assert abs(np.corrcoef(np.arange(n), first)[0, 1]) < 0.1
