"""jaxgng.gng.initialise: smallest_k_mask against a stable sort, the regions and pairs
of the start, eq. 7's farthest starts, and the compacted initialisation."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng.gng.initialise import initialise, pick_candidate, smallest_k_mask
from tests.helpers import SMALL
from tests.helpers import sheet_xyz as sheet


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


def test_rank_bin_is_the_cumulative_rule():
    """rank_bin's row-by-row search against min(sum(cumsum(counts) < k), n - 1) in numpy."""
    from jaxgng.gng.initialise import rank_bin

    rng = np.random.default_rng(7)
    sparse = np.zeros(1 << 16, np.int32)
    sparse[rng.integers(0, 1 << 16, 40)] = rng.integers(1, 9, 40)  # empty rows between counts
    dense = rng.integers(0, 4, 1 << 16).astype(np.int32)
    clumped = np.zeros(1 << 16, np.int32)
    clumped[[255, 256, 40_000]] = [5, 0, 3]  # a row's last bin, the next row's first
    search = jax.jit(rank_bin)
    for counts in (sparse, dense, clumped):
        total = int(counts.sum())
        cumulative = np.cumsum(counts)
        for k in sorted({0, 1, 2, 5, 6, total // 3, total - 1, total, total + 1}):
            want = min(int(np.sum(cumulative < k)), len(counts) - 1)
            got = [int(a) for a in search(jnp.asarray(counts), jnp.int32(k))]
            assert got == [want, int(cumulative[want] - counts[want]), int(counts[want])], k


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


@pytest.mark.parametrize("rank", [1, 2, 3])
def test_partner_is_the_point_of_its_rank_with_duplicates(rank):
    """The partner of each start is the remaining point of rank ``neighbour_rank`` in distance,
    the start itself rank 0, also when points repeat (ties at distance 0 and beyond)."""
    import dataclasses

    rng = np.random.default_rng(3)
    base = rng.uniform(0, 1, (700, 3)).astype(np.float32)
    points = np.concatenate([base, base[:300], base[:100]])  # every third point repeated
    cfg = dataclasses.replace(SMALL, neighbour_rank=rank)
    n = len(points)
    state, labels, _ = initialise(jnp.asarray(points), jnp.ones(n, bool), jax.random.key(2), cfg)
    labels, w = np.asarray(labels), np.asarray(state.weights)
    for t in range(cfg.n_starts):
        start, partner = w[2 * t], w[2 * t + 1]
        d_left = np.sort(np.linalg.norm(points[labels >= t] - start, axis=1))
        np.testing.assert_allclose(np.linalg.norm(partner - start), d_left[rank], atol=1e-7)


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


def test_each_start_is_drawn_from_the_farthest_remaining_points():
    """Eq. 7: start t is one of the B remaining points farthest from start t - 1."""
    points = sheet(3, 4003)
    cfg = jaxgng.GNGConfig(max_nodes=64, n_starts=8, n_phases=3)
    state, labels, per_region = initialise(
        jnp.asarray(points), jnp.ones(len(points), bool), jax.random.key(7), cfg
    )
    labels, b = np.asarray(labels), int(per_region)
    w = np.asarray(state.weights)[:, :3]
    for t in range(1, cfg.n_starts):
        remaining = np.flatnonzero(labels >= t)  # not yet in a region when start t was drawn
        dist = np.linalg.norm(points[remaining] - w[2 * (t - 1)], axis=1)
        farthest = remaining[np.argsort(dist, kind="stable")[-b:]]
        assert any(np.array_equal(points[i], w[2 * t]) for i in farthest), t


def test_farthest_k_matches_a_sort_and_pick_stays_among_candidates():
    rng = np.random.default_rng(1)
    dist = rng.integers(0, 30, 500).astype(np.float32)  # ties
    remaining = rng.uniform(size=500) < 0.7
    k = 40
    # The k farthest of the remaining points, as initialise takes them: the complement of the
    # n_left - k nearest, so ties go the same way as in smallest_k_mask.
    n_left = int(remaining.sum())
    masked = jnp.where(jnp.asarray(remaining), jnp.asarray(dist), jnp.inf)
    got = ~np.asarray(smallest_k_mask(masked, jnp.int32(n_left - k)))
    idx = np.flatnonzero(remaining)
    near_first = idx[np.argsort(dist[idx], kind="stable")]
    want = np.zeros(500, bool)
    want[near_first[len(idx) - k :]] = True
    np.testing.assert_array_equal(got & remaining, want)
    # A zero ticket (probability 2^-32 per point) must not pick a non-candidate.
    candidates = np.zeros(500, bool)
    candidates[[17, 300]] = True
    zero = jnp.zeros(500, jnp.uint32)
    assert int(pick_candidate(jnp.asarray(candidates), zero)) == 17
    tickets = jnp.asarray(rng.integers(0, 2**32, 500, dtype=np.uint64).astype(np.uint32))
    assert candidates[int(pick_candidate(jnp.asarray(candidates), tickets))]
