"""Nearest-node searches: the winner search of batch learning and the quantization error."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng.assignment import check_xyz, lowest_id_at_min, near_boxes, nearest_nodes


def squared_distances(points: jax.Array, nodes: jax.Array) -> jax.Array:
    """f32[C, M]: squared Euclidean distances, computed as sum((p - w)^2).

    The expanded form |p|^2 - 2 p.w + |w|^2 loses most of its digits to cancellation when
    coordinates are metres and node spacing is centimetres, and is no faster on a CPU for
    three features, so it is not used.
    """
    # One plane per coordinate, so XLA fuses the whole [C, M] block into a single loop; the
    # broadcast [C, M, 3] difference followed by a reduction runs 4x slower on XLA:CPU.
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
    return _first_two(dist, jnp.arange(m, dtype=jnp.float32)[None, :], none=m)


def _first_two(dist: jax.Array, ids: jax.Array, none: int):
    """First and second winners along the last axis of ``dist``, named by ``ids``.

    ``ids`` (f32, broadcast against ``dist``) name the nodes: ties go to the lowest id, and
    the winners are reported as ids; ``none`` marks a missing second winner (fewer than two
    finite distances). Returns i32 s1, i32 s2 and f32 d1, the winner's distance.
    """
    d1, s1 = lowest_id_at_min(dist, ids)
    d2, s2 = lowest_id_at_min(jnp.where(ids == s1[..., None], jnp.inf, dist), ids)
    return s1.astype(jnp.int32), jnp.where(jnp.isinf(d2), none, s2.astype(jnp.int32)), d1


def first_min(values: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(min, index of its first occurrence) along the last axis: ``argmin``'s answer.

    XLA:CPU lowers ``argmin`` to a (value, index) reduction that does not vectorise, 5-15x
    slower than two plain ``min`` reductions: the minimum, then the smallest index holding it.
    The index is reduced as a float32, which is exact below 2^24 (checked statically), since
    integer reductions vectorise poorly too. A row of ``+inf`` gives index 0, as ``argmin``.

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


_ANCHORS = 4  # nodes nearest a chunk's centre that bound its points' second-winner distances
_HUGE = 3e38


def _second_smallest(values: list[jax.Array]) -> jax.Array:
    """The elementwise second smallest of four arrays (a sorting network: no sort)."""
    low_a, high_a = jnp.minimum(values[0], values[1]), jnp.maximum(values[0], values[1])
    low_b, high_b = jnp.minimum(values[2], values[3]), jnp.maximum(values[2], values[3])
    return jnp.minimum(jnp.maximum(low_a, low_b), jnp.minimum(high_a, high_b))


def two_nearest_boxed(planes, valid: jax.Array, nodes: jax.Array, active: jax.Array, k: int):
    """``two_nearest`` for G compact chunks of points, each searched among at most ``k`` nodes.

    A chunk's candidates are the active nodes whose squared distance to the chunk's bounding
    box is at most ``bound``: the largest, over the chunk's valid points, of the squared
    distance to the second nearest of the ``_ANCHORS`` nodes nearest the box centre. Two
    distinct nodes lie within ``bound`` of every point, so its first and second winners, and
    every node tying with them, lie within ``bound`` of the point, hence of the box: they are
    all candidates. In float32 too: a coordinate's gap to the box is at most its difference to
    the point, and rounding is monotone, so a node's computed box distance never exceeds its
    computed distance to a point of the box. The candidates are taken in index order and keep
    their node indices as ids, so ties go to the lower index: when a chunk has at most ``k``
    candidates (``proved``), its answer is the full search's, bit for bit.

    Everything is on coordinate planes ([G, C] and [G, M] arrays): arrays with 3 or 4 in the
    innermost axis do not vectorise on XLA:CPU (several times slower), and the anchors come
    from masked minima, not ``top_k`` or a sort, for the same reason.

    Args:
      planes: three f32[G, C], the chunks' x, y, z; valid: bool[G, C].
      nodes: f32[M, 3]; active: bool[M]; k: static, ``k < M``.

    Returns:
      s1, s2: i32[G, C] winners (``M`` for no second winner); d1: f32[G, C] squared distance
      to the winner; proved: bool[G], True where the answer is exact (or the chunk is empty).
    """
    m = nodes.shape[0]
    node_planes = [nodes[:, j] for j in range(3)]
    low = [jnp.min(jnp.where(valid, q, _HUGE), axis=1) for q in planes]
    high = [jnp.max(jnp.where(valid, q, -_HUGE), axis=1) for q in planes]
    centre = [0.5 * (lo + hi) for lo, hi in zip(low, high)]
    to_centre = sum((node_planes[j][None, :] - centre[j][:, None]) ** 2 for j in range(3))
    to_centre = jnp.where(active[None, :], to_centre, jnp.inf)
    ids = jnp.arange(m, dtype=jnp.float32)
    to_anchor = []
    for _ in range(_ANCHORS):
        nearest, anchor = lowest_id_at_min(to_centre, ids[None, :])
        anchor = jnp.minimum(anchor, m - 1).astype(jnp.int32)  # a row of inf: no active node
        to_centre = jnp.where(
            ids[None, :] == anchor[:, None].astype(jnp.float32), jnp.inf, to_centre
        )
        d = sum((planes[j] - node_planes[j][anchor][:, None]) ** 2 for j in range(3))
        to_anchor.append(jnp.where(jnp.isfinite(nearest)[:, None], d, jnp.inf))
    bound = jnp.max(jnp.where(valid, _second_smallest(to_anchor), 0.0), axis=1)  # [G]
    near = active[None, :] & near_boxes(low, high, node_planes, bound)
    n_near = jnp.sum(near, axis=1, dtype=jnp.int32)
    # The k lowest node indices among the candidates (top_k's indices only, used whole: its
    # fast path), padded with non-candidates that are masked out below.
    slots = lax.top_k(jnp.where(near, -ids[None, :], -_HUGE), k)[1]  # [G, k]
    usable = jnp.take_along_axis(near, slots, axis=1)
    dist = sum((planes[j][:, :, None] - node_planes[j][slots][:, None, :]) ** 2 for j in range(3))
    dist = jnp.where(usable[:, None, :], dist, jnp.inf)
    s1, s2, d1 = _first_two(dist, slots.astype(jnp.float32)[:, None, :], none=m)
    proved = ((n_near <= k) & jnp.isfinite(bound)) | ~jnp.any(valid, axis=1)
    return s1, s2, d1, proved


def two_nearest_block(planes, valid: jax.Array, nodes: jax.Array, active: jax.Array, k: int):
    """``two_nearest`` for G chunks: the proved candidate search, the full one where it fails.

    The G chunks are searched together with ``k`` candidates (``two_nearest_boxed``: one
    vectorised step, since XLA:CPU runs a loop of small steps far below its speed on large
    ones); the chunks it cannot prove, and only those, are then searched in full, one by one.
    (A second tier, the failed chunks again with ``4 k`` candidates, was 10-15 % faster over
    the fused cloud but doubled what is compiled: not adopted.)

    Args:
      planes: three f32[G, C], the chunks' x, y, z; valid: bool[G, C].
      nodes: f32[M, 3]; active: bool[M]; k: static, ``k < M``.

    Returns:
      s1, s2: i32[G, C]; d1: f32[G, C] as ``two_nearest``; fell_back: bool[G], the chunks that
      needed the full search.
    """
    s1, s2, d1, proved = two_nearest_boxed(planes, valid, nodes, active, k)
    fell_back = ~proved
    (failed,) = jnp.nonzero(fell_back, size=len(fell_back), fill_value=0)

    def full(i, found):
        chunk = failed[i]
        points = jnp.stack([q[chunk] for q in planes], axis=1)
        exact = two_nearest(points, nodes, active)
        return tuple(f.at[chunk].set(e) for f, e in zip(found, exact))

    found = lax.fori_loop(0, jnp.sum(fell_back, dtype=jnp.int32), full, (s1, s2, d1))
    return (*found, fell_back)


def nearest_distances(points_xyz, nodes_xyz) -> np.ndarray:
    """f32[D]: the exact Euclidean distance from each point to its nearest node.

    The search is ``jaxgng.assign``'s (one kernel, ``jaxgng.assignment``): memory stays bounded
    and shapes are padded to size buckets so clouds of similar sizes share a compiled program.
    """
    points = check_xyz(points_xyz, "points_xyz")
    nodes = check_xyz(nodes_xyz, "nodes_xyz")
    if len(nodes) == 0:
        raise ValueError("nodes_xyz is empty: a quantization error needs at least one node")
    return nearest_nodes(points, nodes)[1]


def quantization_error(points_xyz, nodes_xyz) -> float:
    """The paper's eq. 36: mean Euclidean distance from each point to its nearest node.

    Args:
      points_xyz: f32[D, 3] (or [D, 6]; only xyz is used), or an Open3D PointCloud.
      nodes_xyz: f32[m, 3] (or [m, 6]), e.g. the nodes of ``export_graph``.

    Returns:
      The mean distance, accumulated in float64.
    """
    return float(np.mean(nearest_distances(points_xyz, nodes_xyz), dtype=np.float64))
