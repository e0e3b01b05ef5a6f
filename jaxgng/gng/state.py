"""The network state: a fixed-capacity pytree of arrays, and its export to node/edge arrays."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxgng._compile.programs import serialize_as
from jaxgng._util.origin import restore, state_origin

# Node errors at or above this are refused in a loaded or continued map: far above any error a fit
# accumulates (alpha x points x squared distance: about 1e19 for 1e9 points 1e5 m apart), far
# below float32's 3.4e38, which eq. 35's e1 + e2 would overflow into inf.
ERROR_LIMIT = 1e30


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GNGState:
    """A growing neural gas with room for ``M`` nodes; only ``active`` slots are nodes.

    Shapes never change during learning: growth fills free slots, deletion clears them.
    Free slots hold zeros (finite), never NaN. Arrays may carry a leading batch axis when the
    state comes from ``fit_batch``.

    Attributes:
      weights: f32[M, F] node features, F = 3 (xyz) or 6 (xyz + rgb in [0, 1]).
      error: f32[M] accumulated node error.
      active: bool[M] which slots hold a node.
      edges: bool[M, M] symmetric adjacency; no self loops; no edge touches a free slot.
      fresh: bool[M] nodes inserted by the latest growth: the next update does not delete them
        for having won no point (they had no chance to), as the authors' code does by starting
        a new node's activation count at 1.
      origin: None, or f32[3] (f32[C, 3] for a batch): the point of the input's frame that
        ``weights`` are relative to. ``fit`` sets it for a cloud whose mean lies 256 m or more
        from the origin (``jaxgng._util.origin``: its mean rounded to whole metres, exact in
        float32), so that the map keeps float32's detail; ``export_graph`` adds it back in float64.
        None (no leaf: the pytree of earlier versions) for every other map; the jitted programs
        never see it. Zeros mark the near cameras of a batch that has far ones.
    """

    weights: jax.Array
    error: jax.Array
    active: jax.Array
    edges: jax.Array
    fresh: jax.Array
    origin: jax.Array | None = None

    @property
    def capacity(self) -> int:
        return self.weights.shape[-2]

    @property
    def n_features(self) -> int:
        return self.weights.shape[-1]

    def n_active(self) -> jax.Array:
        """i32[] (or i32[C] for a batch): the number of nodes."""
        return jnp.sum(self.active, axis=-1, dtype=jnp.int32)


serialize_as(GNGState, "jaxgng.GNGState")  # stored programs take and return it


def empty_state(max_nodes: int, n_features: int) -> GNGState:
    """A state with no node."""
    return GNGState(
        weights=jnp.zeros((max_nodes, n_features), jnp.float32),
        error=jnp.zeros((max_nodes,), jnp.float32),
        active=jnp.zeros((max_nodes,), bool),
        edges=jnp.zeros((max_nodes, max_nodes), bool),
        fresh=jnp.zeros((max_nodes,), bool),
    )


def export_graph(state: GNGState) -> tuple[np.ndarray, np.ndarray]:
    """The active nodes and their edges as numpy arrays, re-indexed to ``0..m-1``.

    Args:
      state: one (unbatched) network; index a ``fit_batch`` result first (``select(state, c)``).

    Returns:
      nodes: f32[m, F] the active nodes in slot order, in the input cloud's frame; f64[m, F]
        for a map with an ``origin`` (a cloud far from the origin), whose positions are the
        float32 weights plus the origin, added in float64.
      edges: i32[k, 2] each undirected edge once, with ``edges[:, 0] < edges[:, 1]``.
    """
    active = np.asarray(state.active)
    if active.ndim != 1:
        raise ValueError(
            f"export_graph takes one network; this state has a batch axis of {active.shape[0]}: "
            "use jaxgng.select(state, camera) first"
        )
    slots = np.flatnonzero(active)
    nodes = restore(np.asarray(state.weights)[slots].astype(np.float32), state_origin(state))
    adjacency = np.asarray(state.edges)[np.ix_(slots, slots)]
    i, j = np.nonzero(np.triu(adjacency, k=1))
    return nodes, np.stack([i, j], axis=1).astype(np.int32)


def select(state: GNGState, index: int) -> GNGState:
    """Camera ``index`` of a batched state (from ``fit_batch``)."""
    return jax.tree_util.tree_map(lambda leaf: leaf[index], state)
