"""Nearest-node searches: the winner search of batch learning and the quantization error."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng.assignment import check_xyz, lowest_id_at_min, nearest_nodes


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
    s1, s2, d1, _ = _two_nearest(points, nodes, active)
    return s1, s2, d1


def _two_nearest(points, nodes, active, ids=None, none=None):
    """``two_nearest`` plus d2; ``ids`` (f32[M], default ``0..M-1``) name the nodes: ties go to
    the lowest id and the winners are reported as ids; ``none`` (default M) marks a missing
    second winner."""
    m = nodes.shape[0]
    if ids is None:
        ids = jnp.arange(m, dtype=jnp.float32)
    none = m if none is None else none
    dist = jnp.where(active[None, :], squared_distances(points, nodes), jnp.inf)
    d1, s1 = lowest_id_at_min(dist, ids)
    others = jnp.where(ids[None, :] == s1[:, None], jnp.inf, dist)
    d2, s2 = lowest_id_at_min(others, ids)
    return s1.astype(jnp.int32), jnp.where(jnp.isinf(d2), none, s2.astype(jnp.int32)), d1, d2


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


def two_nearest_near(points: jax.Array, valid: jax.Array, nodes, active, k: int):
    """``two_nearest`` for a compact chunk of points, searched among ``k`` candidate nodes.

    The candidates are the ``k`` active nodes nearest the centre ``c`` of the chunk's valid
    points; ties among them go to the lower node index, as in the full search. Every node left out
    is at least ``b`` from ``c``, ``b`` the distance of the nearest one left out, hence at least
    ``b - r`` from every point (``r`` the chunk's radius about ``c``). When ``b - r`` exceeds
    every valid point's second-winner distance among the candidates (with a margin for float
    rounding), no node left out can be a first or second winner, nor tie with one: the
    answer is the full search's, and ``proved`` is True. Otherwise the caller falls back to
    the full search.

    Args:
      points: f32[C, 3]; valid: bool[C]; nodes: f32[M, 3]; active: bool[M].
      k: static, ``k < M``: the number of candidates.

    Returns:
      s1, s2, d1 as ``two_nearest`` (indices into ``nodes``, ``M`` for no second winner), and
      proved: bool[], whether they are exact for every valid point.
    """
    m = nodes.shape[0]
    huge = jnp.float32(3e38)
    low = jnp.min(jnp.where(valid[:, None], points, huge), axis=0)
    high = jnp.max(jnp.where(valid[:, None], points, -huge), axis=0)
    centre = 0.5 * (low + high)
    radius = jnp.sqrt(jnp.max(jnp.where(valid, jnp.sum((points - centre[None]) ** 2, axis=1), 0.0)))
    to_centre = sum((nodes[:, j] - centre[j]) ** 2 for j in range(3))  # planes: fuses on CPU
    to_centre = jnp.where(active, to_centre, jnp.inf)
    # Only top_k's indices, used whole: XLA:CPU then runs its fast partial-sort top-k, where
    # reading top_k's values or one of its entries made the whole search ~10x slower.
    nearest = lax.top_k(-to_centre, k)[1]
    taken = jnp.zeros(m, bool).at[nearest].set(True)
    left_out = jnp.sqrt(jnp.min(jnp.where(taken, jnp.inf, to_centre)))  # inf: <= k active
    # The candidates keep their node indices as ids, so ties go to the lower node index
    # without sorting the candidates.
    ids = nearest.astype(jnp.float32)
    s1, s2, d1, d2 = _two_nearest(points, nodes[nearest], active[nearest], ids=ids, none=m)
    reach = jnp.sqrt(jnp.max(jnp.where(valid, d2, 0.0)))  # inf: some point lacks a 2nd winner
    scale = radius + reach + jnp.max(jnp.abs(centre))
    proved = jnp.isfinite(reach) & (
        jnp.isinf(left_out) | (left_out - radius > reach + 1e-5 * (scale + left_out))
    )
    return s1, s2, d1, proved


def two_nearest_chunks(points, valid, nodes, active, k: int, block: int = 16):
    """``two_nearest`` of every chunk: the proved candidate search, the full one where it fails.

    The candidate searches of ``block`` chunks run as one vectorised step (XLA:CPU runs a
    loop of small steps far below its speed on large ones); the chunks whose proof fails, and
    only those, are then searched in full, one by one.

    Args:
      points: f32[n, C, 3] chunks of compact point sets; valid: bool[n, C].
      nodes: f32[M, 3]; active: bool[M]; k: static, ``k < M``, candidates per chunk.
      block: static, chunks per vectorised step.

    Returns:
      s1, s2: i32[n, C]; d1: f32[n, C] as ``two_nearest``; and fell_back: bool[n], the chunks
      (holding a valid point) that needed the full search.
    """
    n = points.shape[0]

    def near(xs):
        return two_nearest_near(xs[0], xs[1], nodes, active, k)

    # Whole blocks only: a remainder would be a second vectorised copy of the search to compile.
    block = min(block, n)
    extra = -n % block
    if extra:
        points = jnp.pad(points, ((0, extra), (0, 0), (0, 0)))
        valid = jnp.pad(valid, ((0, extra), (0, 0)))
    s1, s2, d1, proved = (a[:n] for a in lax.map(near, (points, valid), batch_size=block))
    points, valid = points[:n], valid[:n]
    fell_back = ~proved & jnp.any(valid, axis=1)
    (failed,) = jnp.nonzero(fell_back, size=n, fill_value=0)

    def full(i, found):
        chunk = failed[i]
        exact = two_nearest(points[chunk], nodes, active)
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
