"""Distributed initialisation (Alg. 1, eqs. 6-13) with fixed shapes and masks."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng.gng.config import GNGConfig
from jaxgng.gng.state import GNGState, empty_state
from jaxgng.gng.winners import first_min


def smallest_k_mask(dist: jax.Array, k: jax.Array) -> jax.Array:
    """bool[D]: exactly the ``k`` smallest of ``dist``, ties taken in index order.

    Args:
      dist: f32[D] non-negative distances, ``+inf`` where a point must not be taken.
      k: i32[], ``0 <= k <=`` the number of finite entries.
    """
    return smallest_k_masks(dist, [k])[0]


def smallest_k_masks(dist: jax.Array, ks) -> list[jax.Array]:
    """``smallest_k_mask`` for several ``k`` over the same distances, sharing their work.

    A radix select on the float bits: a non-negative float32's bit pattern, read as an
    unsigned integer, orders as the float does (``+inf`` last). A histogram of the high 16
    bits (one scatter-add over ``D``) finds the bin holding the k-th smallest (``rank_bin``), a
    histogram of the low 16 bits of that bin's values the exact value: two passes per ``k``
    where sorting ``D`` values, or bisecting on the value (~25 counting passes), costs 5-10x
    more on XLA:CPU (2026-12-15, commit 73b123c, the 2-core CPU VM). Only values tied across the
    threshold need the running count that takes the first of them, and that runs only when such a
    tie exists.

    Args:
      dist: f32[D] non-negative distances, ``+inf`` where a point must not be taken.
      ks: a list of i32[], each ``0 <= k <=`` the number of finite entries.

    Returns:
      One bool[D] per ``k``.
    """
    bits = lax.bitcast_convert_type(dist, jnp.uint32)
    high = (bits >> 16).astype(jnp.int32)
    high_count = jnp.zeros(_BINS, jnp.int32).at[high].add(1)
    ks = [jnp.asarray(k, jnp.int32) for k in ks]
    # The bin of each k-th smallest: the first whose cumulative count reaches k.
    tops, befores = zip(*(rank_bin(high_count, k)[:2] for k in ks))
    # One scatter gives the low-bit histograms of every k's bin: a value goes to the first k
    # whose bin holds it, and a k whose bin an earlier k shares reads that k's histogram.
    low = (bits & 0xFFFF).astype(jnp.int32)
    target = jnp.full(bits.shape, len(ks) * _BINS, jnp.int32)
    for j in reversed(range(len(ks))):
        target = jnp.where(high == tops[j], j * _BINS + low, target)
    low_counts = jnp.zeros(len(ks) * _BINS, jnp.int32).at[target].add(1, mode="drop")
    masks = []
    for j, (k, top) in enumerate(zip(ks, tops)):
        source = jnp.int32(j)
        for i in reversed(range(j)):
            source = jnp.where(tops[i] == top, i, source)
        low_count = lax.dynamic_slice(low_counts, (source * _BINS,), (_BINS,))
        before = befores[j]
        bottom, in_bin_before, in_bin = rank_bin(low_count, k - before)
        threshold = (top.astype(jnp.uint32) << 16) | bottom.astype(jnp.uint32)
        at_or_below = before + in_bin_before + in_bin

        def with_ties(threshold=threshold, k=k, below=before + in_bin_before):
            tied = bits == threshold
            room = k - below
            return (bits < threshold) | (tied & (jnp.cumsum(tied, dtype=jnp.int32) <= room))

        mask = lax.cond(at_or_below == k, lambda t=threshold: bits <= t, with_ties)
        masks.append(mask & (k > 0))
    return masks


_BINS = 1 << 16  # histogram bins of each radix pass (16 bits of the float)
_ROW = 1 << 8  # bins per row of ``rank_bin``'s two-level search


def rank_bin(counts: jax.Array, k: jax.Array):
    """The first bin whose cumulative count reaches ``k`` (the last bin if none does).

    ``min(sum(cumsum(counts) < k), n - 1)``, found row by row: the cumulative counts of the
    ``_ROW``-bin rows, then of the bins of the one row that holds the answer. Integer sums,
    so the same bin exactly, without the cumulative sum of every bin, which XLA:CPU computes
    as a reduce-window at about 3 ns a bin: three of them over 65,536 bins took about a fifth
    of a depth frame's initialisation (21 of 102 ms, 2026-12-25, the 2-core CPU VM).

    Args:
      counts: i32[n] non-negative, ``n`` a multiple of ``_ROW``.
      k: i32[].

    Returns:
      ``(bin, before, count)``, i32[] each: the bin, the count of the bins before it and its
      own count (``cumsum(counts)[bin] == before + count``).
    """
    grid = counts.reshape(-1, _ROW)
    row_totals = jnp.sum(grid, axis=1, dtype=jnp.int32)  # shared by calls on the same counts (CSE)
    row_end = jnp.cumsum(row_totals)
    row = jnp.minimum(jnp.sum(row_end < k, dtype=jnp.int32), grid.shape[0] - 1)
    start = row_end[row] - row_totals[row]
    within = start + jnp.cumsum(grid[row])  # the cumulative counts of the row's bins
    column = jnp.minimum(jnp.sum(within < k, dtype=jnp.int32), _ROW - 1)
    count = grid[row, column]
    return row * _ROW + column, within[column] - count, count


def pick_candidate(candidates: jax.Array, ticket: jax.Array) -> jax.Array:
    """i32[]: the candidate with the largest ticket (u32[D]), ties to the lower index.

    The ticket's top 24 bits are compared, as float32 (exact below 2^24), since XLA:CPU's
    integer and arg- reductions are several times slower than its float ones; a tie in 24 bits
    (probability about ``n / 2^24`` for ``n`` candidates) goes to the lower index. Candidates
    score ``1 + ticket`` and everyone else 0, so the pick is a candidate even when every
    candidate's ticket is 0.
    """
    score = jnp.where(candidates, (ticket >> 8).astype(jnp.float32) + 1.0, 0.0)
    return first_min(-score)[1]


def mix32(x: jax.Array) -> jax.Array:
    """A bijective 32-bit integer hash (lowbias32): cheap per-point tickets from one random word."""
    x = x ^ (x >> 16)
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> 16)


# Clouds of at least this many rows (after bucketing) are compacted during the initialisation.
# The compaction is one more loop body to compile (1.6 s -> 3.2 s for the fused cloud's bucket
# of 1,310,720 rows), for about 25 % of the initialisation of large clouds (fused cloud 924 ->
# 707 ms; 2026-12-19, commit 956865f, the 2-core CPU VM): worth it where a fit takes seconds,
# not for a depth frame (at most 307,200 points, a 327,680-row bucket), where it saved 13 ms
# of an 0.1 s initialisation for 0.9 s more compiling (2026-12-24, commit 9bad0e5, the same VM).
COMPACT_ROWS = 1 << 19


def start_stages(n_starts: int) -> list[int]:
    """The starts after which ``initialise`` compacts its arrays: half-way.

    After start t at most ``D (1 - t / n_starts) + t`` rows are left (``_left_bound``), so the
    second half of the starts reads half the rows. A second compaction three quarters in saved
    5 % more of the fused cloud's initialisation (675 against 707 ms, 195 against 204 ms for
    frame-000999, the same maps) for 1.4 s more compiling (2026-12-19, commit 956865f, the 2-core
    CPU VM): not worth it.
    """
    return [n_starts // 2] if n_starts >= 2 else []


def _left_bound(n_rows: int, done: int, n_starts: int) -> int:
    """The most rows that can remain after ``done`` starts over ``n_rows`` rows (a static size).

    ``n_valid - done * (n_valid // n_starts) <= n_valid (1 - done / n_starts) + done``, rounded
    up to a multiple of 1024: XLA:CPU ran the starts over 655,385 rows twice as long as over
    655,360 or 655,488 (its loops vectorise whole blocks of rows).
    """
    bound = -(-n_rows * (n_starts - done) // n_starts) + done
    return min(n_rows, -(-bound // 1024) * 1024)


def start_salts(key: jax.Array, n_starts: int) -> jax.Array:
    """u32[n_starts]: the random word each start's tickets are hashed with (``initialise``).

    Kept apart from ``initialise`` so that a fit can draw them in a small program of its own:
    every threefry call site is one more large kernel to compile (``fitting._randoms``).
    """
    return jax.vmap(lambda t: jax.random.bits(jax.random.fold_in(key, t), (), jnp.uint32))(
        jnp.arange(n_starts, dtype=jnp.int32)
    )


def initialise(
    points: jax.Array,
    valid: jax.Array,
    key: jax.Array | None,
    cfg: GNGConfig,
    *,
    compact_rows: int = COMPACT_ROWS,
    salts: jax.Array | None = None,
):
    """Place ``n_starts`` pairs of nodes spread over the cloud and split it into regions.

    For each start t (eqs. 7-13): pick a random point of the "far end" of the remaining data,
    i.e. among the ``B`` remaining points farthest from the previous start (the paper keeps the
    data sorted by distance to the previous start and draws from its last batch); pair it with
    the point of rank ``cfg.neighbour_rank`` in distance (rank 0 is the start itself, so rank 2
    is the paper's "third closest"), join them by an edge, and take the ``B = n_valid // eta``
    nearest remaining points as region t. The first start is drawn from the whole cloud: before
    any sorting, the paper's "last batch" is whatever the input order puts last (the bottom rows
    of a depth image), which should not matter to the user.

    The points already in a region take no further part, so in clouds of ``compact_rows`` rows
    or more, at ``start_stages`` the remaining rows are gathered, in their order, into arrays
    of the static size ``_left_bound``: every choice (the tickets, hashed from the original
    row; the ties, to the lower row) is the same as without compacting, bit for bit (tested).

    Args:
      points: f32[D, F].
      valid: bool[D] which rows are points (False rows are padding and never used).
      key: the random key of the initialisation (None when ``salts`` are given).
      cfg: static config.
      compact_rows: static; compact clouds of at least this many rows (``COMPACT_ROWS``).
      salts: u32[n_starts], ``start_salts(key, cfg.n_starts)`` drawn beforehand; default:
        drawn here from ``key``.

    Returns:
      state: the initial network, ``2 * n_starts`` nodes.
      labels: i32[D] the region of each point, ``n_starts`` for the points in none (padding
        and the ``n_valid % n_starts`` left over).
      per_region: i32[] ``B``, the number of points in each region.
    """
    n_points, n_features = points.shape
    eta = cfg.n_starts
    if salts is None:
        salts = start_salts(key, eta)
    n_valid = jnp.sum(valid, dtype=jnp.int32)
    per_region = n_valid // eta
    state = empty_state(cfg.max_nodes, n_features)

    def start(rows, planes, t, carry):
        picks, labels, remaining, candidates = carry
        # A uniform pick among the candidates: the largest hashed ticket, the hash seeded by one
        # random word per start (threefry for every point would cost more than the selection).
        first = pick_candidate(candidates, mix32(rows.astype(jnp.uint32) ^ salts[t]))
        dist = sum((plane - plane[first]) ** 2 for plane in planes)
        # The start is rank 0; drop it and the next ranks below neighbour_rank. By selects
        # that XLA fuses into the reductions, not writes into a copy of the distances.
        dist = jnp.where(remaining, dist, jnp.inf)
        slot = jnp.arange(dist.shape[0], dtype=jnp.int32)
        dropped = slot == first
        for _ in range(cfg.neighbour_rank - 1):
            dropped = dropped | (slot == first_min(jnp.where(dropped, jnp.inf, dist))[1])
        second = first_min(jnp.where(dropped, jnp.inf, dist))[1]

        # Region t is the B nearest remaining points; the next start's candidates are the B
        # farthest, i.e. the remaining points outside the n_left - B nearest (the region is
        # among those). One radix select gives both; after the last start the "candidates" are
        # just the leftover points, which is what this gives too.
        n_left = n_valid - t * per_region
        region, near = smallest_k_masks(dist, [per_region, n_left - per_region])
        labels = jnp.where(region, t, labels)
        remaining = remaining & ~region
        candidates = remaining & ~near

        # the cloud rows of nodes 2t and 2t + 1; the [M, M] edges are built after the loop, not
        # carried through it (50 copies of 4 MB cost 30 % of a depth frame's initialisation)
        picks = picks.at[2 * t].set(rows[first]).at[2 * t + 1].set(rows[second])
        return picks, labels, remaining, candidates

    rows = jnp.arange(n_points, dtype=jnp.int32)
    planes = [points[:, k] for k in range(3)]  # one array per coordinate: faster on XLA:CPU
    labels = jnp.full((n_points,), eta, jnp.int32)
    carry = (jnp.zeros(2 * eta, jnp.int32), labels, valid, valid)
    stages = start_stages(eta) if n_points >= compact_rows else []
    done, labels_out = 0, labels
    for stop in [*stages, eta]:
        body = functools.partial(start, rows, planes)  # this stage's rows: the loop's constants
        picks, labels, remaining, candidates = lax.fori_loop(done, stop, body, carry)
        # The rows a later stage labelled go back to their places (a leftover row keeps eta).
        labels_out = labels if done == 0 else labels_out.at[rows].set(labels, mode="drop")
        done = stop
        if stop < eta:
            size = _left_bound(n_points, done, eta)
            (keep,) = jnp.nonzero(remaining, size=size, fill_value=n_points)
            gather = jnp.minimum(keep, n_points - 1)
            filled = keep < n_points
            # the compacted rows index the current arrays: map them to the cloud's rows
            rows = jnp.where(filled, rows[gather], n_points)
            planes = [plane[gather] for plane in planes]
            remaining, candidates = (mask[gather] & filled for mask in (remaining, candidates))
            carry = (picks, jnp.full((size,), eta, jnp.int32), remaining, candidates)
    active = jnp.arange(cfg.max_nodes) < 2 * eta
    weights = state.weights.at[: 2 * eta].set(points[picks])
    pair = jnp.arange(2 * eta, dtype=jnp.int32)
    edges = state.edges.at[pair, pair ^ 1].set(True)  # 2t <-> 2t + 1
    state = GNGState(
        weights=weights, error=state.error, active=active, edges=edges, fresh=state.fresh
    )
    return state, labels_out, per_region
