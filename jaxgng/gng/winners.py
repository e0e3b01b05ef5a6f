"""The winner search of batch learning: the first and second nearest nodes of each signal.

Positions only (the paper's position-only winners); ties go to the lower node index, as
``argmin`` does (``lowest_id_at_min``). Exact: the block search proves each chunk's winners
or searches it again, so it equals the full search bit for bit.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax import lax

from jaxgng._util.curves import spatial_order


def squared_distances(points: jax.Array, nodes: jax.Array) -> jax.Array:
    """f32[C, M]: squared Euclidean distances, computed as sum((p - w)^2).

    The expanded form |p|^2 - 2 p.w + |w|^2 loses most of its digits to cancellation when
    coordinates are metres and node spacing is centimetres, and is no faster on a CPU for
    three features, so it is not used.
    """
    # One plane per coordinate, so XLA fuses the whole [C, M] block into a single loop; the
    # broadcast [C, M, 3] difference followed by a reduction runs 4x slower on XLA:CPU
    # (2026-12-14, commit 414bfad, the 2-core CPU VM).
    total = None
    for k in range(points.shape[1]):
        plane = (points[:, k, None] - nodes[None, :, k]) ** 2
        total = plane if total is None else total + plane
    return total


def two_nearest(points: jax.Array, nodes: jax.Array, active: jax.Array):
    """First and second winners of each point among the active nodes (eqs. 16-18), exactly.

    The winner is the ``argmin`` of the float32 squared distances, ties to the lower index, and
    the second winner the ``argmin`` with the winner masked out: the same answer as a stable
    sort. (jaxgng 0.1.0 packed the node index into a distance's low bits, which made distances
    within 2.4e-4 of each other ties and capped M at 2048.)

    Args:
      points: f32[C, 3] positions.
      nodes: f32[M, 3] node positions.
      active: bool[M].

    Returns:
      s1: i32[C] winner; s2: i32[C] second winner, ``M`` where fewer than two nodes are active;
      d1: f32[C] squared distance to the winner.
    """
    m = nodes.shape[0]
    dist = jnp.where(active[None, :], squared_distances(points, nodes), jnp.inf)
    return _first_two(dist, jnp.arange(m, dtype=jnp.float32)[None, :], none=m)[:3]


def _first_two(dist: jax.Array, ids: jax.Array, none: int):
    """First and second winners along the last axis of ``dist``, named by ``ids``.

    ``ids`` (f32, broadcast against ``dist``) name the nodes: ties go to the lowest id, and
    the winners are reported as ids; ``none`` marks a missing second winner (fewer than two
    finite distances). Returns i32 s1, i32 s2, and f32 d1 and d2, their distances.
    """
    d1, s1 = lowest_id_at_min(dist, ids)
    d2, s2 = lowest_id_at_min(jnp.where(ids == s1[..., None], jnp.inf, dist), ids)
    return s1.astype(jnp.int32), jnp.where(jnp.isinf(d2), none, s2.astype(jnp.int32)), d1, d2


def first_min(values: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(min, index of its first occurrence) along the last axis: ``argmin``'s answer.

    XLA:CPU lowers ``argmin`` to a (value, index) reduction that does not vectorise, 5-15x
    slower than two plain ``min`` reductions (2026-12-15, commit 73b123c, the 2-core CPU VM): the
    minimum, then the smallest index holding it. The index is reduced as a float32, which is exact
    below 2^24 (checked statically), since integer reductions vectorise poorly too. A row of
    ``+inf`` gives index 0, as ``argmin``.

    Args:
      values: f32[..., n], no NaN.

    Returns:
      f32[...] the minima and i32[...] their first indices.
    """
    n = values.shape[-1]
    if n >= 2**24:
        return jnp.min(values, axis=-1), jnp.argmin(values, axis=-1).astype(jnp.int32)
    lowest, first = lowest_id_at_min(values, jnp.arange(n, dtype=jnp.float32))
    return lowest, jnp.where(first < n, first, 0.0).astype(jnp.int32)


# Nodes per block of the winner search's node index: blocks of 8 Hilbert-consecutive nodes have
# boxes a node spacing or two wide, so a chunk's nearest blocks hold fewer far nodes than blocks
# of 16 did: with 64 candidates (8 blocks) a depth frame's warm fit took 323-384 ms against
# 416 ms with blocks of 16 and 128 candidates, the fused cloud 1.27-1.48 against 1.62-1.71 s,
# the same maps (2026-12-24, alternating in one process; learning.search_candidates).
NODE_BLOCK = 8


# A chunk the search cannot prove is searched again in this many times the blocks.
RETRY_PICKS = 4
# The chunks of one search step pick their blocks among this many times their picks
# (``_nearest_blocks``): on frame-000999's full map its phase 6 took 49.6 -> 38.1 ms, phase 3
# 16.3 -> 15.0, phases 1-2 the same (2026-12-25, alternating in one process, the 2-core CPU VM;
# 2 times was slower in phase 3, 3 and 6 times no faster).
POOL_PICKS = 4


_HUGE = 3e38


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class NodeBlocks:
    """The active nodes in Hilbert order, cut into blocks of ``NODE_BLOCK``, each with its box.

    Built once per mini-batch (``node_blocks``): the nodes do not move while a batch is learned.

    Attributes:
      ids: f32[B, S] each entry's node index (f32: the ids are reduced as floats, exact below
        2^24), ``M`` for the padding after the last active node.
      planes: three f32[B, S], the entries' x, y, z; ``3e38`` for padding, so that its squared
        distance to any point is ``inf``.
      low, high: three f32[B] each, the corners of each block's box (of its active nodes).
    """

    ids: jax.Array
    planes: list
    low: list
    high: list


def node_blocks(nodes: jax.Array, active: jax.Array, size: int = NODE_BLOCK) -> NodeBlocks:
    """The block index of the active nodes: nodes f32[M, 3], active bool[M]; size static."""
    m = nodes.shape[0]
    n_blocks = -(-m // size)
    pad = n_blocks * size - m
    order = spatial_order(nodes, active)  # active nodes first, along the Hilbert curve
    order = jnp.concatenate([order, jnp.zeros(pad, jnp.int32)])
    ok = (jnp.arange(n_blocks * size) < m) & active[order]
    ids = jnp.where(ok, order, m).astype(jnp.float32).reshape(n_blocks, size)
    planes = [jnp.where(ok, nodes[order, j], _HUGE).reshape(n_blocks, size) for j in range(3)]
    ok = ok.reshape(n_blocks, size)
    return NodeBlocks(
        ids=ids,
        planes=planes,
        low=[jnp.min(q, axis=1) for q in planes],
        high=[jnp.max(jnp.where(ok, q, -_HUGE), axis=1) for q in planes],
    )


def two_nearest_indexed(planes, valid: jax.Array, blocks: NodeBlocks, n_pick: int, none: int):
    """``two_nearest`` for G compact chunks, each searched in ``n_pick`` blocks near it.

    A chunk's candidates are the nodes of ``n_pick`` blocks whose boxes are near its bounding
    box (``_nearest_blocks``, over B block distances, not over M nodes: the cost of choosing
    candidates no longer grows with the map). Its answer is proved when every block not
    picked lies farther from the chunk's box than ``bound``, the largest squared distance from
    a valid point of the chunk to its second winner among the candidates: a node outside them
    is then farther from every point than that point's second candidate, so it is neither a
    winner nor tied with one, and the candidates (which keep their node ids, so ties go to
    the lower index) give the full search's answer bit for bit. In float32 too: a gap between
    boxes is at most the difference of two coordinates in them, and rounding is monotone, so a
    block's computed box distance never exceeds a computed point-to-node distance.

    Everything is on coordinate planes: arrays with 3 in the innermost axis do not vectorise
    on XLA:CPU.

    Args:
      planes: three f32[G, C], the chunks' x, y, z; valid: bool[G, C].
      blocks: from ``node_blocks``; n_pick: static, blocks searched per chunk.
      none: the id reported for a missing second winner (M).

    Returns:
      s1, s2: i32[G, C] winners; d1: f32[G, C] squared distance to the winner; proved: bool[G],
      True where the answer is exact (or the chunk is empty).
    """
    n_blocks = blocks.ids.shape[0]
    n_pick = min(n_pick, n_blocks)
    low = [jnp.min(jnp.where(valid, q, _HUGE), axis=1) for q in planes]
    high = [jnp.max(jnp.where(valid, q, -_HUGE), axis=1) for q in planes]
    to_block = sum(
        jnp.maximum(
            jnp.maximum(
                blocks.low[j][None, :] - high[j][:, None], low[j][:, None] - blocks.high[j][None, :]
            ),
            0.0,
        )
        ** 2
        for j in range(3)
    )  # [G, B]
    pick = _nearest_blocks(to_block, n_pick)
    n_chunks = pick.shape[0]
    ids = blocks.ids[pick].reshape(n_chunks, 1, -1)
    dist = sum(
        (planes[j][:, :, None] - blocks.planes[j][pick].reshape(n_chunks, 1, -1)) ** 2
        for j in range(3)
    )
    s1, s2, d1, d2 = _first_two(dist, ids, none)
    bound = jnp.max(jnp.where(valid, d2, 0.0), axis=1)  # [G]
    near = to_block <= bound[:, None]
    # every block that near is one of the picked blocks (which are distinct)
    outside = jnp.sum(near, axis=1) == jnp.sum(jnp.take_along_axis(near, pick, axis=1), axis=1)
    proved = (outside & jnp.isfinite(bound)) | ~jnp.any(valid, axis=1)
    return s1, s2, d1, proved


def _nearest_blocks(to_block: jax.Array, n_pick: int) -> jax.Array:
    """i32[G, n_pick]: for each of G chunks, ``n_pick`` distinct blocks near it, from the box
    distances f32[G, B].

    XLA:CPU's ``top_k`` compares through a called function, about 30 us for 16 rows of 250
    blocks: at M = 2000 the largest single cost of a search step. So the step first keeps the
    ``POOL_PICKS * n_pick`` blocks nearest to any of its chunks (one row), and each chunk takes
    its nearest among those; a step spread over more blocks than that (its chunks' boxes touch
    more than half the pool: a sparse batch) takes each chunk's nearest of all blocks. Which
    blocks are searched only sets the speed: the proof in ``two_nearest_indexed`` asks that
    every block near enough be searched, whichever were picked.
    """
    n_chunks, n_blocks = to_block.shape
    pool = POOL_PICKS * n_pick

    def each_of_all():
        return lax.top_k(-to_block, n_pick)[1]

    if n_chunks == 1 or pool >= n_blocks:
        return each_of_all()
    nearest_any = jnp.min(to_block, axis=0)  # [B]

    def from_pool():
        pooled = lax.top_k(-nearest_any, pool)[1]  # [pool]
        return pooled[lax.top_k(-to_block[:, pooled], n_pick)[1]]

    spread = 2 * jnp.sum(nearest_any == 0.0) > pool
    return lax.cond(spread, each_of_all, from_pool)


def two_nearest_block(planes, valid, nodes, active, blocks: NodeBlocks, n_pick: int):
    """``two_nearest`` for G chunks: the proved block search, a wider one, the full one.

    The G chunks are searched together (``two_nearest_indexed``: one vectorised step, since
    XLA:CPU runs a loop of small steps far below its speed on large ones); each chunk it
    cannot prove is searched again, alone, in ``RETRY_PICKS`` times as many blocks (when that
    is under half of the nodes), and only a chunk that fails that too is searched in full.
    The retry is for sparse batches (a continued fit's phase 3 holds 2 points per node: a
    32-point chunk spans a dozen nodes and half the chunks fail the first search): at M = 2000
    it reads a quarter of the full search's distances.

    Args:
      planes: three f32[G, C], the chunks' x, y, z; valid: bool[G, C].
      nodes: f32[M, 3]; active: bool[M]; blocks: ``node_blocks(nodes, active)``.
      n_pick: static, blocks searched per chunk.

    Returns:
      s1, s2: i32[G, C]; d1: f32[G, C] as ``two_nearest``; fell_back: bool[G], the chunks that
      needed the full search.
    """
    none = nodes.shape[0]
    s1, s2, d1, proved = two_nearest_indexed(planes, valid, blocks, n_pick, none=none)
    (failed,) = jnp.nonzero(~proved, size=len(proved), fill_value=0)

    # A retry that reads half the nodes or more saves too little over the full search to pay
    # for compiling it (the phase program's M/4 and M/2 slot bounds at M = 2000).
    wide = RETRY_PICKS * n_pick
    retried = 2 * wide * blocks.ids.shape[1] < nodes.shape[0]

    def retry(i, carry):
        found, fell_back = carry
        chunk = failed[i]
        points = jnp.stack([q[chunk] for q in planes], axis=1)
        if retried:
            one = [q[chunk][None] for q in planes]
            *near, wide_proved = two_nearest_indexed(
                one, valid[chunk][None], blocks, wide, none=none
            )
            proved_again = wide_proved[0]
            exact = lax.cond(
                proved_again,
                lambda: tuple(a[0] for a in near),
                lambda: two_nearest(points, nodes, active),
            )
        else:
            proved_again, exact = jnp.asarray(False), two_nearest(points, nodes, active)
        found = tuple(f.at[chunk].set(e) for f, e in zip(found, exact))
        return found, fell_back.at[chunk].set(~proved_again)

    n_failed = jnp.sum(~proved, dtype=jnp.int32)
    start = ((s1, s2, d1), jnp.zeros_like(proved))
    found, fell_back = lax.fori_loop(0, n_failed, retry, start)
    return (*found, fell_back)


def lowest_id_at_min(values, ids):
    """(min, lowest of ``ids`` f32 where it is reached) along the last axis: argmin's answer.

    Two plain ``min`` reductions, the ids reduced as float32 (exact below 2^24): XLA:CPU's
    ``argmin`` is a (value, index) reduction that does not vectorise (``nearest.first_min``).
    """
    lowest = jnp.min(values, axis=-1)
    at_min = values == lowest[..., None]
    return lowest, jnp.min(jnp.where(at_min, ids, jnp.float32(3e38)), axis=-1)
