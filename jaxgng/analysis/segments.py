"""Segments of a map: its connected components (the paper's section 5.6), and their colours.

Section 5.6 of the paper separates walls from the walkable floor by treating subsets of nodes
with no edge between them as clusters. ``clusters`` labels them, largest first, and
``segment_colors`` gives each label a fixed colour for files and figures.
"""

from __future__ import annotations

import numpy as np

# Twenty distinct colours (matplotlib's tab20, reordered so neighbouring labels contrast);
# labels past twenty wrap around. Unlabelled nodes (-1) are grey.
_PALETTE = np.array(
    [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
        (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (127, 127, 127),
        (174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213),
        (196, 156, 148), (247, 182, 210), (219, 219, 141), (158, 218, 229), (57, 59, 121),
    ],
    np.float32,
) / 255.0  # fmt: skip
_UNLABELLED = np.array([0.6, 0.6, 0.6], np.float32)


def clusters(nodes, edges, *, min_size: int = 1) -> np.ndarray:
    """Connected components of a map, as one label per node.

    Args:
      nodes: f32[m, F] the map's nodes (``jaxgng.export_graph``); only their count is used,
        but they are checked (finite, at least one).
      edges: i32[k, 2] node index pairs (either order, duplicates allowed).
      min_size: components with fewer nodes get label -1.

    Returns:
      i32[m]: 0 for the largest component, 1 for the next, ...; equal sizes are ordered by
      their lowest node index; -1 for nodes of components smaller than ``min_size``.
    """
    nodes, edges = check_map(nodes, edges)
    m = len(nodes)
    if isinstance(min_size, bool) or not isinstance(min_size, (int, np.integer)) or min_size < 1:
        raise ValueError(f"min_size must be a positive int; got {min_size!r}")
    # imported here: scipy.sparse costs 0.3-0.5 s of `import jaxgng` (2026-12-19, commit
    # d6f4ab6, the 2-core CPU VM) for users who never call this
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])), shape=(m, m))
    n_parts, raw = connected_components(graph, directed=False)
    sizes = np.bincount(raw, minlength=n_parts)
    first = np.full(n_parts, m)
    np.minimum.at(first, raw, np.arange(m))
    ranked = np.lexsort((first, -sizes))  # largest first, then lowest first node
    rank = np.empty(n_parts, np.int32)
    rank[ranked] = np.arange(n_parts, dtype=np.int32)
    labels = rank[raw]
    labels[sizes[raw] < min_size] = -1
    return labels


def segment_colors(labels) -> np.ndarray:
    """f32[n, 3] rgb in [0, 1] for i32[n] segment labels: a fixed palette, grey for -1."""
    labels = np.asarray(labels)
    if labels.ndim != 1 or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels must be i32[n]; got {labels.dtype}{list(labels.shape)}")
    colors = _PALETTE[np.maximum(labels, 0) % len(_PALETTE)]
    colors[labels < 0] = _UNLABELLED
    return colors


def check_map(nodes, edges) -> tuple[np.ndarray, np.ndarray]:
    """A map's nodes f32[m, F] and edges i64[k, 2], checked (errors name the fix)."""
    if hasattr(nodes, "active") and hasattr(nodes, "edges"):
        raise TypeError("nodes is a GNGState; pass nodes, edges = jaxgng.export_graph(state)")
    nodes = np.asarray(nodes)
    if nodes.ndim != 2 or nodes.shape[1] < 3:
        raise ValueError(f"nodes must be [m, 3] or [m, 6]; got shape {nodes.shape}")
    if len(nodes) == 0:
        raise ValueError("nodes is empty: a map with no node has no segment; fit a map first")
    if not np.issubdtype(nodes.dtype, np.floating) or not np.isfinite(nodes).all():
        raise ValueError("nodes must be finite floats; drop the rows holding NaN or Inf")
    return nodes.astype(np.float32), _check_edges(edges, len(nodes))


def _check_edges(edges, m: int) -> np.ndarray:
    edges = np.asarray(edges)
    if edges.size == 0:
        return np.zeros((0, 2), np.int64)
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"edges must be [k, 2] node index pairs; got shape {edges.shape}")
    if not np.issubdtype(edges.dtype, np.integer):
        raise TypeError(f"edges must hold integer node indices; got {edges.dtype}")
    if edges.min() < 0 or edges.max() >= m:
        raise ValueError(
            f"edges index nodes outside 0..{m - 1} (got {edges.min()}..{edges.max()}): "
            "give the edges of these nodes, as export_graph returns them"
        )
    return edges.astype(np.int64)
