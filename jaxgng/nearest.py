"""Nearest-node searches: the winner search of batch learning and the quantization error."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng.assignment import check_xyz, nearest_nodes

_NO_KEY = np.uint32(0xFFFFFFFF)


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
    """First and second winners of each point among the active nodes (eqs. 16-18).

    Each squared distance is turned into one 32-bit key: its float bits (monotone for
    non-negative floats) with the low ``ceil(log2 M)`` bits replaced by the node index, so one
    integer ``min`` gives the winner and a second ``min`` with the winner masked out gives the
    second winner. That is two passes over the ``[C, M]`` block instead of the four an exact
    argmin pair costs on XLA:CPU. The price: distances that agree in their top
    ``24 - ceil(log2 M)`` significant bits (relative 2.4e-4 at M = 2000) count as tied, and a tie
    goes to the lower index, as ``argmin`` does for exact ties.

    Args:
      points: f32[C, 3] positions.
      nodes: f32[M, 3] node positions.
      active: bool[M].

    Returns:
      s1: i32[C] winner; s2: i32[C] second winner, ``M`` where fewer than two nodes are active;
      d1: f32[C] exact squared distance to the winner.
    """
    m = nodes.shape[0]
    index_bits = max(1, (m - 1).bit_length())
    low = np.uint32((1 << index_bits) - 1)
    dist = jnp.maximum(squared_distances(points, nodes), 0.0)
    keys = (lax.bitcast_convert_type(dist, jnp.uint32) & ~low) | jnp.arange(m, dtype=jnp.uint32)[
        None, :
    ]
    keys = jnp.where(active[None, :], keys, _NO_KEY)
    k1 = jnp.min(keys, axis=1)
    k2 = jnp.min(jnp.where(keys == k1[:, None], _NO_KEY, keys), axis=1)
    s1 = (k1 & low).astype(jnp.int32)
    s2 = jnp.where(k2 == _NO_KEY, m, (k2 & low).astype(jnp.int32))
    d1 = jnp.sum((points - nodes[s1]) ** 2, axis=-1)
    return s1, s2, d1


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
