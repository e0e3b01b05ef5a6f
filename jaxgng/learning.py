"""Batch learning (Alg. 3), network update (Alg. 4) and growth (Alg. 5): pure, unbatched functions.

Each takes one network; callers ``jax.vmap`` them for several cameras. Nothing here raises
under jit: a full network stops growing and says so through its node count.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from jax import lax

from jaxgng.config import GNGConfig
from jaxgng.nearest import two_nearest, two_nearest_chunks
from jaxgng.state import GNGState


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
      full_searches: i32[] chunks whose winners needed the full search (the candidate search
        could not prove them); a diagnostic, unused by ``update``.
    """

    delta_winner: jax.Array
    delta_neighbour: jax.Array
    count_winner: jax.Array
    count_neighbour: jax.Array
    error: jax.Array
    pair_edges: jax.Array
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


def search_chunk(n_rows: int, slots: int, largest: int) -> int:
    """Points per chunk of the winner search: about one node's share of the batch.

    A chunk is a run of the batch in Hilbert order; its box then holds a node or two, and a
    few dozen candidates prove its winners. A sparse batch (the early phases of a full map: 17
    points per node in phase 1 of the fused cloud) gets short chunks, whose boxes stay small;
    a dense one gets ``largest``. Measured on the fused cloud against 2000 nodes (with a
    two-tier search, 32 then 128 candidates): 34k points, 85 ms in 32-point chunks and 121 ms
    in 256-point ones; the whole cloud, 440 ms in 256-point chunks and 847 ms in 64-point
    ones. The chunking changes no result.
    """
    share = n_rows / max(slots, 1)
    return min(largest, max(32, 1 << max(0, math.ceil(math.log2(max(share, 1.0))))))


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
    present, moves with the same deltas. The batch is processed in chunks of at most
    ``cfg.chunk_size`` points (``search_chunk``) so that at most ``chunk_size * M`` distances
    exist at once. Everything the paper
    writes as products with one-hot or adjacency matrices reduces to per-node sums of the
    points each node won (``sum_x``, ``n_won``): the neighbour terms are then
    ``edges @ sum_x`` and ``edges @ n_won``, an [M, M] x [M, F] product instead of a
    [lambda, M] one.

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
    n_rows, n_features = batch.shape
    m = state.capacity
    slots = m if slots is None else min(slots, m)
    candidate_search = 0 < cfg.candidates < slots
    chunk = search_chunk(n_rows, slots, cfg.chunk_size) if candidate_search else cfg.chunk_size
    chunk = min(chunk, n_rows)
    n_chunks = -(-n_rows // chunk)
    pad = n_chunks * chunk - n_rows
    batch = jnp.pad(batch, ((0, pad), (0, 0)))
    valid = jnp.pad(valid, (0, pad))
    nodes_xyz = state.weights[:slots, :3]
    searched = state.active[:slots]
    chunks = batch[:, :3].reshape(n_chunks, chunk, 3)
    valid_chunks = valid.reshape(n_chunks, chunk)
    if candidate_search:
        s1, s2, d1, fell_back = two_nearest_chunks(
            chunks, valid_chunks, nodes_xyz, searched, cfg.candidates
        )
    else:

        def full_search(xs):
            # Padding sits at the end of the batch (see batches.phase_batch): chunks holding no
            # point are skipped.
            points, ok = xs
            skip = lambda: (  # noqa: E731
                jnp.zeros(chunk, jnp.int32),
                jnp.zeros(chunk, jnp.int32),
                jnp.zeros(chunk, jnp.float32),
            )
            return lax.cond(jnp.any(ok), lambda: two_nearest(points, nodes_xyz, searched), skip)

        s1, s2, d1 = lax.map(full_search, (chunks, valid_chunks))
        fell_back = jnp.any(valid_chunks, axis=1)
    s1, s2, d1 = s1.reshape(-1), s2.reshape(-1), d1.reshape(-1)
    s2 = jnp.where(s2 == slots, m, s2)
    first = jnp.where(valid, s1, m)  # out of range: dropped by the scatters below
    second = jnp.where(valid, s2, m)
    # One scatter per sum over the whole batch (per-chunk scatters in a loop cost more).
    sum_x = jnp.zeros((m, n_features), jnp.float32).at[first].add(batch, mode="drop")
    n_won = jnp.zeros((m,), jnp.float32).at[first].add(1.0, mode="drop")
    error = jnp.zeros((m,), jnp.float32).at[first].add(point_error(d1, cfg), mode="drop")
    full = jnp.sum(fell_back, dtype=jnp.int32)
    pairs = jnp.zeros((m, m), bool).at[first, second].set(True, mode="drop")
    pairs = pairs.at[second, first].set(True, mode="drop")  # eq. 26's edges are undirected

    weights = state.weights
    adjacency = state.edges.astype(jnp.float32)
    # Sums of the points won by each node's neighbours. HIGHEST: accelerators would otherwise
    # multiply in TF32/bf16 (10-bit mantissas: millimetres lost on metre coordinates).
    highest = lax.Precision.HIGHEST
    near_sum = jnp.matmul(adjacency, sum_x, precision=highest)
    near_count = jnp.matmul(adjacency, n_won, precision=highest)
    return Accumulators(
        delta_winner=cfg.alpha * (sum_x - n_won[:, None] * weights),
        delta_neighbour=cfg.beta * (near_sum - near_count[:, None] * weights),
        count_winner=n_won,
        count_neighbour=near_count,
        error=cfg.alpha * error,
        pair_edges=pairs,
        full_searches=full,
    )


def _without(state: GNGState, keep: jax.Array) -> GNGState:
    """Delete the nodes where ``keep`` is False, and their edges; free slots are zeroed.

    A deletion that would leave fewer than two nodes is skipped: on a degenerate cloud (all
    points equal, so one node wins everything) the map keeps its last pair instead of vanishing.
    """
    active = state.active & keep
    active = jnp.where(jnp.sum(active) >= 2, active, state.active)
    return dataclasses.replace(
        state,
        weights=jnp.where(active[:, None], state.weights, 0.0),
        error=jnp.where(active, state.error, 0.0),
        active=active,
        edges=state.edges & active[:, None] & active[None, :],
        fresh=state.fresh & active,
    )


def _without_isolated(state: GNGState) -> GNGState:
    return _without(state, jnp.any(state.edges, axis=1))


def update(state: GNGState, acc: Accumulators, key: jax.Array, cfg: GNGConfig) -> GNGState:
    """Apply one mini-batch's accumulators (eqs. 25-29).

    Moves every node by its averaged winner and neighbour deltas, replaces the edges by the
    batch's first/second-winner pairs, deletes isolated nodes, discounts all errors by delta, and
    with probability ``prune_probability`` deletes every node that won no point (except nodes
    inserted by the growth just before, see ``GNGState.fresh``). A deletion can leave a
    neighbour without edges; such nodes are deleted too, so that the network never holds an
    isolated node (the paper does not say; Alg. 4 deletes isolated nodes before the inactive
    ones).

    Args:
      state: the network the accumulators were learned on.
      acc: from ``learn``.
      key: decides whether inactive nodes are deleted in this update.
      cfg: static config.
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
    state = _without_isolated(state)
    state = dataclasses.replace(state, error=state.error * cfg.delta)
    prune = jax.random.uniform(key) < cfg.prune_probability
    spared = state.fresh if cfg.spare_new_nodes else jnp.zeros_like(state.fresh)
    keep = (acc.count_winner > 0) | spared

    def pruned(state):
        return _without_isolated(_without(state, keep))

    # Without a deletion every active node already has an edge: nothing to do (and no [M, M]
    # passes to pay for) in the 90 % of updates that do not delete.
    state = lax.cond(prune, pruned, lambda state: state, state)
    return dataclasses.replace(state, fresh=jnp.zeros_like(state.fresh))


def growth_count(state: GNGState, cfg: GNGConfig) -> jax.Array:
    """i32[]: g of eq. 30, the number of active nodes whose error exceeds the percentile.

    The percentile is numpy's default (linear interpolation) over the active nodes only.
    """
    m_active = jnp.sum(state.active, dtype=jnp.int32)
    ordered = jnp.sort(jnp.where(state.active, state.error, jnp.inf))
    rank = (cfg.growth_percentile / 100.0) * jnp.maximum(m_active - 1, 0).astype(jnp.float32)
    below = jnp.floor(rank).astype(jnp.int32)
    above = jnp.minimum(below + 1, jnp.maximum(m_active - 1, 0))
    low, high = ordered[below], ordered[above]
    threshold = low + (high - low) * (rank - below.astype(jnp.float32))
    return jnp.sum(state.active & (state.error > threshold), dtype=jnp.int32)


def grow(state: GNGState, cfg: GNGConfig) -> GNGState:
    """Insert ``growth_count`` nodes, one at a time, while the network has room (eqs. 30-35).

    Each new node goes halfway (all features) between the node of highest error and its
    neighbour of highest error; their edge is replaced by two edges through the new node; the
    two errors are multiplied by rho and the new node gets their mean (after the reduction,
    as eq. 35 is written). Only nodes with at least one edge can be the highest-error node, so
    every insertion has a neighbour to split towards. New nodes are marked ``fresh``.
    """
    m = state.capacity
    wanted = growth_count(state, cfg)
    n_inserts = jnp.minimum(wanted, m - jnp.sum(state.active, dtype=jnp.int32))

    def insert(_, carry):
        # Scalar-conditional writes instead of a select over whole arrays: an [M, M] copy per
        # insertion would cost more than everything else in growth.
        state, has_edge = carry
        candidates = state.active & has_edge
        ok = jnp.any(candidates)
        q1 = jnp.argmax(jnp.where(candidates, state.error, -jnp.inf))
        q2 = jnp.argmax(jnp.where(state.edges[q1], state.error, -jnp.inf))
        q3 = jnp.argmin(state.active)  # first free slot
        e1 = jnp.where(ok, state.error[q1] * cfg.rho, state.error[q1])
        e2 = jnp.where(ok, state.error[q2] * cfg.rho, state.error[q2])
        # One scatter of six entries, all computed from the old values: XLA then updates the
        # [M, M] matrix in place instead of copying it per insertion.
        rows = jnp.stack([q1, q2, q1, q3, q2, q3])
        cols = jnp.stack([q2, q1, q3, q1, q3, q2])
        old = state.edges[rows, cols]
        new = jnp.where(jnp.arange(6) < 2, old & ~ok, old | ok)
        edges = state.edges.at[rows, cols].set(new)
        middle = 0.5 * (state.weights[q1] + state.weights[q2])
        state = GNGState(
            weights=state.weights.at[q3].set(jnp.where(ok, middle, state.weights[q3])),
            error=state.error.at[q1]
            .set(e1)
            .at[q2]
            .set(e2)
            .at[q3]
            .set(jnp.where(ok, 0.5 * (e1 + e2), state.error[q3])),
            active=state.active.at[q3].set(ok | state.active[q3]),
            edges=edges,
            fresh=state.fresh.at[q3].set(ok | state.fresh[q3]),
        )
        return state, has_edge.at[q3].set(ok | has_edge[q3])

    state, _ = lax.fori_loop(0, n_inserts, insert, (state, jnp.any(state.edges, axis=1)))
    return state
