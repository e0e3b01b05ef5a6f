"""Batch learning (Alg. 3), network update (Alg. 4) and growth (Alg. 5): pure, unbatched functions.

Each takes one network; callers ``jax.vmap`` them for several cameras. Nothing here raises
under jit: a full network stops growing and says so through its node count.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax import lax

from jaxgng.gng.config import GNGConfig
from jaxgng.gng.state import GNGState
from jaxgng.gng.winners import (
    NODE_BLOCK,
    lowest_id_at_min,
    node_blocks,
    two_nearest,
    two_nearest_block,
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Accumulators:
    """The temporary variables of one mini-batch (section 3.3).

    Attributes:
      delta_winner: f32[M, F] Delta W1 (eq. 20): alpha * sum over the points a node won of (x - w).
      delta_neighbour: f32[M, F] Delta W2 (eq. 21): beta * sum over the points won by a node's
        neighbours of (x - w).
      count_winner: f32[M] A1 (eq. 22): points won.
      count_neighbour: f32[M] A2 (eq. 23): points won by neighbours.
      error: f32[M] the error added to E (eq. 19): alpha * the sum of ``point_error`` over the
        points a node won (d^2, or sqrt(d^2 + error_eps), by ``GNGConfig.node_error``).
      pair_edges: bool[M, M] c-hat (eq. 24): True where some point had this first/second winner
        pair, in either order (symmetric; no diagonal, since the two winners differ).
      linked: bool[M] the nodes that are an end of some pair: ``any(pair_edges, axis=1)``,
        gathered with the pairs, so that the update and growth need no [M, M] reduction
        (0.64 ms each at M = 2000 on the 2-core CPU VM, 2026-12-24).
      full_searches: i32[] chunks whose winners needed the full search (the candidate search
        could not prove them); a diagnostic, unused by ``update``.
    """

    delta_winner: jax.Array
    delta_neighbour: jax.Array
    count_winner: jax.Array
    count_neighbour: jax.Array
    error: jax.Array
    pair_edges: jax.Array
    linked: jax.Array
    full_searches: jax.Array


def slot_bounds(cfg: GNGConfig, block: int = 128) -> list[list[list[int]]]:
    """Static bounds on the slots that can hold a node, per [epoch][phase][learning].

    Growth always fills the lowest free slot and starts from the ``2 * n_starts`` slots of the
    initialisation, so every node sits below the largest node count reached so far. That count
    is bounded: eq. 30 counts the nodes strictly above the interpolated percentile, at most
    ``m - 1 - floor(p (m - 1))`` of ``m`` (one less is allowed for float rounding of the rank),
    and deletions only lower it. The winner search therefore only needs the first ``bound``
    slots, rounded up to ``block``: early updates search a few hundred slots instead of ``M``.
    The list covers the epochs until the bound reaches ``M``; later epochs use ``M``.
    """
    m = 2 * cfg.n_starts
    epochs = []
    while True:
        epoch = []
        for _ in range(cfg.n_phases):
            phase = []
            for _ in range(cfg.learnings_per_phase):
                phase.append(min(cfg.max_nodes, -(-m // block) * block))
                rank_floor = max(0, int(cfg.growth_percentile / 100.0 * (m - 1)) - 1)
                m = min(cfg.max_nodes, m + max(0, m - 1 - rank_floor))
            epoch.append(phase)
        epochs.append(epoch)
        if (
            all(s == cfg.max_nodes for phase in epoch for s in phase)
            or len(epochs) >= cfg.max_epochs
        ):
            return epochs


def product_slots(cfg: GNGConfig, block: int = 128) -> tuple[int, ...]:
    """The sizes of the neighbour product ``fit``'s phase program holds, ascending: about M/4,
    and M.

    A learning multiplies the smallest that covers its ``slot_bounds`` (``learn_rows``'s
    ``bound``): the first epoch's map of 100-600 nodes multiplies 512 rows and columns of the
    edges, not 2000 (the product and its float conversion took 0.99 ms at 2000 against 0.18 ms
    at 512, a map's edges in isolation, 2026-12-25). Only the product is switched; the winner
    search covers all ``M`` slots, whose padding blocks (after the active nodes,
    ``winners.node_blocks``) are never near a chunk. With one search per size, as before, the
    phase program compiled about a third longer for the same warm fits: frame-000999 2.1-2.3 s
    against 1.7 s, three pairs of new processes, cache off; warm fits within the noise, frame
    0.16-0.28 against 0.16-0.17 s, fused cloud 0.56-0.61 against 0.57-0.59 s; the 1 cm clouds of
    ``live_update`` fresh 0.082-0.109 against 0.084-0.097 s, continued 0.056-0.060 against
    0.061-0.066 s (2026-12-25, the 2-core CPU VM, load 1.3-1.9). A third size at M/2 saved
    nothing measurable and compiled 0.5-1.2 s longer (2026-12-24, commit aa8a3d8).
    """
    smallest = -(-cfg.max_nodes // (4 * block)) * block
    return tuple(sorted({min(cfg.max_nodes, smallest), cfg.max_nodes}))


def search_candidates(cfg: GNGConfig, n_rows: int, m: int) -> int:
    """The candidates per chunk of the winner search: ``cfg.candidates``, or for None 64 where
    the cloud holds at least 32 rows per node, 96 below that, and 128 for maps of more than
    2048 nodes.

    The number only sets the speed: every chunk's winners are proved or searched again, so the
    maps are the same bit for bit (the fit digests of frame-000999, its 1 cm voxel cloud, a
    continued fit and the fused cloud unchanged for every count and block size tried). Fewer
    candidates read fewer distances per chunk and prove fewer chunks: dense batches need few,
    sparse ones more, and a failed chunk's retry and full search read more nodes in a larger
    map. Warm fits alternating in one process, cache off, in ms (s for the fused cloud), one
    figure per run (median of 7; 3 at 8192 nodes; 18 pairs continued), blocks of
    ``NODE_BLOCK`` nodes / candidates (2026-12-24, commits d0a686f-305ce1a, the 2-core CPU VM,
    load 1.5-1.9):

    ===========================  =============  ==========  =====  =============  ==========
    cloud                        8 / 64         8 / 96      8/128  16 / 96        16 / 128
    ===========================  =============  ==========  =====  =============  ==========
    frame-000999, 293,525 pts    323, 384, 345  389, 394           364, 542, 359  416, 416
    fused cloud, 1,087,409 pts   1.48, 1.27     1.51, 1.48         2.08, 1.45     1.71, 1.62
    its 1 cm voxels, 28 per node 154            161         168    162            162
    1 cm frame pairs, continued  91             86                                87
    fused, max_nodes = 8192      5.22                       4.92                  6.45
    ===========================  =============  ==========  =====  =============  ==========
    """
    if cfg.candidates is not None:
        return cfg.candidates
    if m > 2048:
        return 128
    return 64 if n_rows >= 32 * m else 96


# Points per chunk of the candidate search: a run of 32 points in Hilbert order has a box a few
# node spacings wide whether a batch holds 2 points per node (a continued fit's phase 3) or 270
# (the fused cloud's last phase). On the final 2000-node maps of frame-000999 and the fused
# cloud, its 8 nearest blocks of 8 nodes prove 97 / 95 % of the chunks of the last phase, 70 /
# 74 % of phase 3's and 21 / 34 % of phase 1's, where the retry in 32 blocks takes over
# (2026-12-24, the rows of epoch 2).
SEARCH_CHUNK = 32


def point_error(d2: jax.Array, cfg: GNGConfig) -> jax.Array:
    """f32[C]: what eq. 19 adds per point (before alpha), from squared distances d2 f32[C]."""
    if cfg.node_error == "squared":
        return d2
    return jnp.sqrt(d2 + cfg.error_eps)


def learn(
    state: GNGState,
    batch: jax.Array,
    valid: jax.Array,
    cfg: GNGConfig,
    slots: int | None = None,
) -> Accumulators:
    """Learn one mini-batch (eqs. 16-24) without touching the network.

    Winners are found by position only (the first three features), as DT-GNG does; colour, if
    present, moves with the same deltas. The batch is processed in chunks (``SEARCH_CHUNK``
    points for the candidate search, at most ``cfg.chunk_size`` for the full one) so that at
    most ``chunk_size * M`` distances exist at once (``learn_rows``, which ``fit``'s phases
    call with the batch's rows).

    Args:
      state: the network.
      batch: f32[N, F] the mini-batch.
      valid: bool[N] which rows of ``batch`` are points.
      cfg: static config.
      slots: static; search winners among the first ``slots`` slots only (all active nodes
        must lie there, see ``slot_bounds``). Default: all ``M``.

    Returns:
      The accumulators of this mini-batch.
    """
    n_rows = batch.shape[0]
    rows = jnp.arange(n_rows, dtype=jnp.int32)
    return learn_rows(state, batch, rows, 0, n_rows, cfg, slots=slots, valid=valid)


def learn_rows(
    state: GNGState,
    points: jax.Array,
    rows: jax.Array,
    start: jax.Array,
    length: jax.Array,
    cfg: GNGConfig,
    slots: int | None = None,
    chunk: int | None = None,
    valid: jax.Array | None = None,
    bound: jax.Array | None = None,
) -> Accumulators:
    """``learn`` of the mini-batch ``points[rows[start : start + length]]``; its length is traced.

    The batch is read ``16 * chunk`` rows at a time (a loop whose trip count follows
    ``length``), so one compiled program learns batches of every length: ``fit`` compiles one
    phase program for all phases. Each step searches its chunks' winners
    (``nearest.two_nearest_block``, or the full search with ``cfg.candidates = 0``) and adds
    them to the per-node sums in row order, so the sums are the one-scatter sums of the whole
    batch. Everything the paper writes as products with one-hot or adjacency matrices reduces
    to per-node sums of the points each node won (``sum_x``, ``n_won``): the neighbour terms
    are then ``edges @ sum_x`` and ``edges @ n_won``, an [M, M] x [M, F] product instead of a
    [lambda, M] one.

    Args:
      state: the network.
      points: f32[D, F] the cloud.
      rows: i32[R] row indices into ``points`` (``batches.phase_rows``); the batch's rows
        should be in Hilbert order, so that each chunk is compact.
      start, length: i32[] the batch is ``rows[start : start + length]``.
      cfg: static config.
      slots: static, as for ``learn``.
      chunk: static, points per chunk of the candidate search; default ``SEARCH_CHUNK``.
      valid: bool[D] optional: rows of ``points`` to leave out (``learn``'s mask).
      bound: i32[] optional, traced: every node lies in the first ``bound`` slots
        (``slot_bounds``); the neighbour product then covers the smallest of
        ``product_slots`` (at most ``slots``) that holds them, a switch, so that one compiled
        learning serves every bound.
    """
    points, rows = jnp.asarray(points), jnp.asarray(rows)  # numpy inputs are indexed by tracers
    valid = None if valid is None else jnp.asarray(valid)
    m = state.capacity
    n_features = points.shape[1]
    slots = m if slots is None else min(slots, m)
    candidates = search_candidates(cfg, points.shape[0], m)
    candidate_search = 0 < candidates < slots
    # The full search is fastest in chunk_size chunks, the candidate search in short ones.
    chunk = min((chunk or SEARCH_CHUNK) if candidate_search else cfg.chunk_size, rows.shape[0])
    n_chunks = min(16, -(-rows.shape[0] // chunk))  # chunks per step
    step = n_chunks * chunk
    nodes_xyz = state.weights[:slots, :3]
    searched = state.active[:slots]
    end = start + length
    if candidate_search:  # the nodes do not move during the batch: index them once
        blocks = node_blocks(nodes_xyz, searched)
        n_pick = -(-candidates // NODE_BLOCK)

    def search(planes, ok):
        if candidate_search:
            return two_nearest_block(planes, ok, nodes_xyz, searched, blocks, n_pick)

        def full_search(xs):
            xyz, inside = jnp.stack(xs[:3], axis=1), xs[3]
            no_ids, no_d = jnp.zeros(chunk, jnp.int32), jnp.zeros(chunk, jnp.float32)
            skip = lambda: (no_ids, no_ids, no_d)  # noqa: E731  a chunk without a point
            return lax.cond(jnp.any(inside), lambda: two_nearest(xyz, nodes_xyz, searched), skip)

        s1, s2, d1 = lax.map(full_search, (*planes, ok))
        return s1, s2, d1, jnp.any(ok, axis=1)

    def learn_step(i, sums):
        totals, pairs, linked, full = sums
        position = start + i * step + jnp.arange(step, dtype=jnp.int32)
        ok = position < end
        index = rows[jnp.minimum(position, rows.shape[0] - 1)]
        if valid is not None:
            ok = ok & valid[index]
        block = points[index]
        planes = [block[:, j].reshape(n_chunks, chunk) for j in range(3)]
        s1, s2, d1, fell_back = search(planes, ok.reshape(n_chunks, chunk))
        s1, s2, d1 = s1.reshape(-1), s2.reshape(-1), d1.reshape(-1)
        first = jnp.where(ok, s1, m)  # out of range: dropped by the scatters below
        second = jnp.where(ok & (s2 < slots), s2, m)
        # One scatter per array (each row adds its point, a count of 1 and its error), not one
        # per sum: every column gets the same additions in the same order, so the same sums.
        gained = [block, jnp.ones((step, 1), jnp.float32), point_error(d1, cfg)[:, None]]
        totals = totals.at[first].add(jnp.concatenate(gained, axis=1), mode="drop")
        # eq. 26's edges are undirected: both directions in one scatter
        ends, others = jnp.concatenate([first, second]), jnp.concatenate([second, first])
        pairs = pairs.at[ends, others].set(True, mode="drop")
        linked = linked.at[jnp.where(others < m, ends, m)].set(True, mode="drop")
        return totals, pairs, linked, full + jnp.sum(fell_back, dtype=jnp.int32)

    sums = (
        jnp.zeros((m, n_features + 2), jnp.float32),  # sum_x, n_won, error
        jnp.zeros((m, m), bool),
        jnp.zeros((m,), bool),
        jnp.zeros((), jnp.int32),
    )
    n_steps = (jnp.maximum(length, 0) + step - 1) // step
    totals, pairs, linked, full = lax.fori_loop(0, n_steps, learn_step, sums)
    sum_x, n_won, error = totals[:, :n_features], totals[:, n_features], totals[:, -1]

    weights = state.weights
    won = totals[:, : n_features + 1]  # sum_x and n_won
    if bound is None:
        near = neighbour_sums(state.edges, won, slots)
    else:
        sizes = sorted({min(size, slots) for size in product_slots(cfg)})
        which = jnp.sum(jnp.asarray(sizes[:-1], jnp.int32) < bound)
        products = [functools.partial(neighbour_sums, size=size) for size in sizes]
        near = lax.switch(which, products, state.edges, won)
    near_sum, near_count = near[:, :n_features], near[:, n_features]
    # The deltas are rounded as eqs. 20-21 write them, before ``update`` divides them by the
    # counts: without the barrier XLA's simplifier may fold the constant beta into the
    # division, beta / (A2 + eps), which rounds 1 ulp apart in some nodes (the fit digests of
    # frame-000999 and the fused cloud changed), and whether it does depends on how the
    # program around it is fused.
    delta_winner, delta_neighbour = lax.optimization_barrier(
        (
            cfg.alpha * (sum_x - n_won[:, None] * weights),
            cfg.beta * (near_sum - near_count[:, None] * weights),
        )
    )
    return Accumulators(
        delta_winner=delta_winner,
        delta_neighbour=delta_neighbour,
        count_winner=n_won,
        count_neighbour=near_count,
        error=cfg.alpha * error,
        pair_edges=pairs,
        linked=linked,
        full_searches=full,
    )


def neighbour_sums(edges: jax.Array, won: jax.Array, size: int) -> jax.Array:
    """f32[M, K]: ``edges @ won``, each node's sums over its neighbours, from the first ``size``
    rows and columns of the edges (bool[M, M]), where every edge must lie; won f32[M, K].

    One product for all of ``won``'s columns (sum_x and n_won), so the matrix is read once. The
    other rows and columns are zeros: the same sums bit for bit for a sixteenth of the [M, M]
    work at M / 4. HIGHEST: accelerators would otherwise multiply in TF32/bf16 (10-bit
    mantissas: millimetres lost on metre coordinates). A select, not ``astype``: XLA:CPU's
    bool -> f32 conversion of [M, M] is slow, and the select fills the same matrix (so the same
    product, bit for bit) about 0.9 ms sooner per learning at M = 2000 (frame-000999's phase 6,
    two learnings: 160.7 against 158.9 ms, 15 alternating calls in one process; 2026-12-24,
    the 2-core CPU VM, load 1.4).
    """
    m = edges.shape[0]
    adjacency = jnp.where(edges[:size, :size], jnp.float32(1.0), jnp.float32(0.0))
    near = jnp.matmul(adjacency, won[:size], precision=lax.Precision.HIGHEST)
    return jnp.pad(near, ((0, m - size), (0, 0)))


def _without(state: GNGState, keep: jax.Array, edges: bool = True) -> GNGState:
    """Delete the nodes where ``keep`` is False, and their edges; free slots are zeroed.

    A deletion that would leave fewer than two nodes is skipped: on a degenerate cloud (all
    points equal, so one node wins everything) the map keeps its last pair instead of vanishing.
    ``edges=False`` (static) leaves the edges as they are, for a caller that knows no edge
    touches a deleted node.
    """
    active = state.active & keep
    active = jnp.where(jnp.sum(active) >= 2, active, state.active)
    return dataclasses.replace(
        state,
        weights=jnp.where(active[:, None], state.weights, 0.0),
        error=jnp.where(active, state.error, 0.0),
        active=active,
        edges=state.edges & active[:, None] & active[None, :] if edges else state.edges,
        fresh=state.fresh & active,
    )


def prune_drawn(key: jax.Array, cfg: GNGConfig) -> jax.Array:
    """bool[]: whether an update deletes the nodes that won no point (eq. 29), drawn from
    ``key`` with probability ``prune_probability``."""
    return jax.random.uniform(key) < cfg.prune_probability


def update(state: GNGState, acc: Accumulators, key: jax.Array, cfg: GNGConfig) -> GNGState:
    """``update_with`` the deletion of eq. 29 drawn from ``key`` (``prune_drawn``)."""
    return update_with(state, acc, prune_drawn(key, cfg), cfg)


def update_with(state: GNGState, acc: Accumulators, prune: jax.Array, cfg: GNGConfig) -> GNGState:
    """Apply one mini-batch's accumulators (eqs. 25-29): ``update_linked``'s map."""
    return update_linked(state, acc, prune, cfg)[0]


def update_linked(state: GNGState, acc: Accumulators, prune: jax.Array, cfg: GNGConfig):
    """Apply one mini-batch's accumulators (eqs. 25-29); also say which nodes have an edge.

    Moves every node by its averaged winner and neighbour deltas, replaces the edges by the
    batch's first/second-winner pairs, deletes isolated nodes, discounts all errors by delta, and
    where ``prune`` (``prune_drawn``) deletes every node that won no point (except nodes
    inserted by the growth just before, see ``GNGState.fresh``). A deletion can leave a
    neighbour without edges; such nodes are deleted too, so that the network never holds an
    isolated node (the paper does not say; Alg. 4 deletes isolated nodes before the inactive
    ones).

    Args:
      state: the network the accumulators were learned on.
      acc: from ``learn``.
      prune: bool[], whether the nodes that won no point are deleted in this update.
      cfg: static config.

    Returns:
      ``(state, linked)``: the new map, and bool[M] its nodes that have an edge
      (``any(state.edges, axis=1)``, for ``grow``).
    """
    weights = (
        state.weights
        + acc.delta_winner / (acc.count_winner + cfg.eps)[:, None]
        + acc.delta_neighbour / (acc.count_neighbour + cfg.eps)[:, None]
    )
    # The winner pairs join active nodes only (winners are searched among them), and are
    # symmetric without a diagonal (``learn``): they are the new edges as they are.
    state = dataclasses.replace(
        state, weights=weights, error=state.error + acc.error, edges=acc.pair_edges
    )
    # Every pair joins two active winners, both linked: deleting the unlinked nodes leaves the
    # edges as they are, so they are not masked (an [M, M] pass).
    state = _without(state, acc.linked, edges=False)
    state = dataclasses.replace(state, error=state.error * cfg.delta)
    spared = state.fresh if cfg.spare_new_nodes else jnp.zeros_like(state.fresh)
    keep = (acc.count_winner > 0) | spared

    def pruned(state):
        state = _without(state, keep)
        # a node the deletion left without an edge goes too; no edge touches it, so the
        # edges, and with them this set, stay as they are
        linked = jnp.any(state.edges, axis=1)
        return _without(state, linked, edges=False), linked

    # Without a deletion every active node already has an edge: nothing to do (and no [M, M]
    # passes to pay for) in the 90 % of updates that do not delete.
    state, linked = lax.cond(prune, pruned, lambda state: (state, acc.linked), state)
    return dataclasses.replace(state, fresh=jnp.zeros_like(state.fresh)), linked


GROWTH_ROUND = 8
"""Candidates looked at per round of ``grow``. A fresh fit of frame-000999 (seed 0) makes its
1,903 insertions in 290 rounds of 8, 226 of 12, 194 of 32; its 24 growths took 12.3 ms with 8,
13.1 with 12, 13.4 with 16 and 51 ms one insertion per loop step (2026-12-24, the 2-core CPU
VM): each candidate's neighbour of highest error is a pass over a row of M, which XLA:CPU does
not vectorise, so a wider window costs more than the rounds it saves."""


def growth_count(state: GNGState, cfg: GNGConfig) -> jax.Array:
    """i32[]: g of eq. 30, the number of active nodes whose error exceeds the percentile.

    The percentile is numpy's default (linear interpolation) over the active nodes only. Its
    two order statistics come from ``_order_statistics`` rather than a sort: XLA:CPU sorts 2000
    floats in 0.26 ms, once per learning, the search takes 0.04 ms (2026-12-24, the 2-core CPU
    VM), and both give the same values, so the same threshold bit for bit.
    """
    m_active = jnp.sum(state.active, dtype=jnp.int32)
    rank = (cfg.growth_percentile / 100.0) * jnp.maximum(m_active - 1, 0).astype(jnp.float32)
    below = jnp.floor(rank).astype(jnp.int32)
    above = jnp.minimum(below + 1, jnp.maximum(m_active - 1, 0))
    low, high = _order_statistics(state.error, state.active, jnp.stack([below, above]))
    threshold = low + (high - low) * (rank - below.astype(jnp.float32))
    return jnp.sum(state.active & (state.error > threshold), dtype=jnp.int32)


def _order_statistics(values: jax.Array, include: jax.Array, ranks: jax.Array) -> jax.Array:
    """f32[K]: the ``ranks``-th smallest (0-based) of ``values[include]``; +inf past the end.

    ``values`` f32[M] are non-negative (node errors: sums of squares or distances), so their
    bits, read as int32, are in the same order as the values and a binary search over the 31
    bits finds each rank with 31 counting passes: the smallest bits b with at least rank + 1
    included values at or below b. The +inf past the end is what a sort that puts the excluded
    values last as +inf would read there.
    """
    bits = lax.bitcast_convert_type(values, jnp.int32)
    counted = include[None, :]

    def halve(_, bounds):
        low, high = bounds
        middle = low + (high - low) // 2
        enough = jnp.sum(counted & (bits[None, :] <= middle[:, None]), axis=1) > ranks
        return jnp.where(enough, low, middle + 1), jnp.where(enough, middle, high)

    infinity = lax.bitcast_convert_type(jnp.float32(jnp.inf), jnp.int32)
    start = (jnp.zeros_like(ranks), jnp.full_like(ranks, infinity))
    _, found = lax.fori_loop(0, 31, halve, start)
    return lax.bitcast_convert_type(found, jnp.float32)


def grow(
    state: GNGState, cfg: GNGConfig, linked: jax.Array | None = None, window: int = GROWTH_ROUND
) -> GNGState:
    """Insert ``growth_count`` nodes by the one-at-a-time rule while there is room (eqs. 30-35).

    Each new node goes halfway (all features) between the node of highest error and its
    neighbour of highest error; their edge is replaced by two edges through the new node; the
    two errors are multiplied by rho and the new node gets their mean (after the reduction,
    as eq. 35 is written). Only nodes with at least one edge can be the highest-error node, so
    every insertion has a neighbour to split towards. New nodes are marked ``fresh``.
    ``linked``: bool[M] ``any(state.edges, axis=1)`` when the caller has it (``update_linked``).

    The insertions are made in rounds, each the longest run of the one-at-a-time rule that can
    be told in advance from the ``window`` candidates of highest error (``_round``), so the
    result is that rule's, bit for bit, in a fraction of its loop steps (a fresh fit of a depth
    frame: 1,903 insertions in 290 rounds), each of which costs launches more than arithmetic
    on XLA:CPU. Errors are sums of non-negative terms, so ``top_k``'s order (-0.0 below +0.0)
    is the first-maximum order of the rule.
    """
    m = state.capacity
    window = min(window, m)
    wanted = growth_count(state, cfg)
    n_inserts = jnp.minimum(wanted, m - jnp.sum(state.active, dtype=jnp.int32))
    (free,) = jnp.nonzero(~state.active, size=m, fill_value=m - 1)
    ids = jnp.arange(m, dtype=jnp.float32)

    def one_round(carry):
        state, has_edge, done = carry
        state, has_edge, made = _round(
            state, has_edge, free, done, n_inserts - done, ids, window, cfg
        )
        # No candidate left (``made`` 0): the rule's remaining steps change nothing.
        return state, has_edge, jnp.where(made == 0, n_inserts, done + made)

    linked = jnp.any(state.edges, axis=1) if linked is None else linked
    state, _, _ = lax.while_loop(
        lambda c: c[2] < n_inserts, one_round, (state, linked, jnp.int32(0))
    )
    return state


def _round(state, has_edge, free, done, left, ids, window, cfg):
    """Make the first r <= ``window`` insertions of the one-at-a-time rule at once.

    The ``window`` candidates of highest error, in the rule's order (descending, the lower index
    first on ties: ``top_k``), are the rule's next picks q1 as long as each one's row and value
    are those it had at the round's start: the j-th is taken when neither it nor any of its
    neighbours is an earlier pick's q1 or q2 (so its q2, which is read from its row, and the
    errors it is compared with are unchanged) and its error exceeds every error the earlier
    insertions wrote (rho e1, rho e2 and their mean), strictly, so that a tie goes to the next
    round, where ``top_k`` breaks it as the rule does. The first pick is always the rule's, so
    a round makes at least one insertion while a candidate is left. Within a run, the picks'
    q1, q2 and new slots q3 are all different, so one scatter per array writes them.
    Returns (state, has_edge, r).
    """
    m = state.capacity
    top, q1 = lax.top_k(jnp.where(state.active & has_edge, state.error, -jnp.inf), window)
    rows = state.edges[q1]  # bool[window, M]
    q2 = lowest_id_at_min(-jnp.where(rows, state.error, -jnp.inf), ids)[1].astype(jnp.int32)
    e1 = top * cfg.rho
    e2 = state.error[q2] * cfg.rho
    mean = 0.5 * (e1 + e2)
    j = jnp.arange(window)
    earlier = j[None, :] < j[:, None]  # [j, i]: i before j
    written = jnp.maximum(jnp.maximum(e1, e2), mean)
    highest_written = jnp.max(jnp.where(earlier, written[None, :], -jnp.inf), axis=1)
    touched = rows[:, q1] | rows[:, q2] | (q1[:, None] == q2[None, :])
    stop = (
        jnp.any(touched & earlier, axis=1)
        | ~(top > highest_written)  # also stops at -inf: no candidate left
        | (j >= left)
    )
    made = jnp.min(jnp.where(stop, j, window)).astype(jnp.int32)
    take = j < made
    q3 = free[jnp.minimum(done + j, m - 1)]
    # Entries past the run go out of bounds and are dropped.
    q1w, q2w, q3w = (jnp.where(take, q, m) for q in (q1, q2, q3))
    rows_at = jnp.concatenate([q1w, q2w, q1w, q3w, q2w, q3w])
    cols_at = jnp.concatenate([q2w, q1w, q3w, q1w, q3w, q2w])
    linked_now = jnp.arange(6 * window) >= 2 * window
    edges = state.edges.at[rows_at, cols_at].set(linked_now, mode="drop")
    middle = 0.5 * (state.weights[q1] + state.weights[q2])
    state = dataclasses.replace(
        state,
        weights=state.weights.at[q3w].set(middle, mode="drop"),
        error=state.error.at[q1w]
        .set(e1, mode="drop")
        .at[q2w]
        .set(e2, mode="drop")
        .at[q3w]
        .set(mean, mode="drop"),
        active=state.active.at[q3w].set(True, mode="drop"),
        edges=edges,
        fresh=state.fresh.at[q3w].set(True, mode="drop"),
    )
    return state, has_edge.at[q3w].set(True, mode="drop"), made
