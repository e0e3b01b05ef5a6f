"""Point-to-node assignment (``jaxgng.assign``) and the quantization error (eq. 36): the exact
nearest node of every point.

A brute-force search of a million points against 2000 nodes costs 2e9 distances. Most of them
are pointless: a node far from a patch of points cannot be the nearest to any of them. So the
points are put in Hilbert-curve order (``jaxgng._util.curves``), which keeps each run of a chunk's
points in a small box, and each chunk searches only the nodes that can win one of its points:

* ``bound``: the largest distance from a point of the chunk to the nearest of the
  ``_ANCHORS`` nodes nearest the box centre. Every point's nearest node lies within ``bound``
  of it, hence within ``bound`` of the box.
* the candidates are the nodes whose distance to the box is at most ``bound`` (plus a relative
  margin for float rounding), searched in tiers (``_TIERS``): a chunk with more candidates
  than a tier holds tries the next; a chunk with more than the last (one whose box is wide, or
  holding a point far from every node) is searched again in ``_PIECES`` pieces, whose boxes
  are mostly small, and a piece left over searches all nodes.

The chunk size follows the points per node: about ``_POINTS_PER_NODE`` nodes' share of points,
so that a chunk's box holds a few nodes. Over the fused 1.09M-point cloud and 2000 nodes this is
4x fewer distances than one anchor node, 512-point chunks and tiers of 128 and 512 candidates
(measured 0.93 s against 0.52-0.60 s: 2026-12-15, commit ed323d4, the 2-core CPU VM); Hilbert
order takes 0.58 s where Morton order takes 0.77 s in one process (2026-12-15, commit 4c7f36e,
the same VM): no chunk crosses a jump of the curve.

The search is exact: every node that ties for the minimum is a candidate, candidates are taken
in index order, and the first minimum wins, so a tie goes to the lower index as ``argmin``
does. The distances are the same float32 ``sum((p - w)^2)`` a brute-force search computes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng._compile.buckets import bucket_length
from jaxgng._compile.programs import StoredProgram
from jaxgng._util.curves import grid_cells, hilbert_codes
from jaxgng._util.open3d import as_points
from jaxgng._util.origin import F32_MAX, choose_origin, shift
from jaxgng.gng.state import GNGState
from jaxgng.gng.winners import lowest_id_at_min


def nearest_distances(points_xyz, nodes_xyz) -> np.ndarray:
    """f32[D]: the exact Euclidean distance from each point to its nearest node.

    The search is ``jaxgng.assign``'s (one kernel, ``jaxgng.analysis.assign``): memory stays bounded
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

    Raises:
      ValueError: no points (the mean of nothing), no nodes, or rows holding NaN or Inf.
    """
    distances = nearest_distances(points_xyz, nodes_xyz)
    if len(distances) == 0:
        raise ValueError(
            "points_xyz is empty: a quantization error needs at least one point (an empty "
            "Open3D PointCloud, or every row dropped?)"
        )
    return float(np.mean(distances, dtype=np.float64))


_CHUNKS = (64, 128, 256, 512)  # points per chunk: a chunk's box should hold a few nodes


_POINTS_PER_NODE = 4  # the chunk is the smallest size above this many nodes' share of points


_PIECES = 8  # a chunk whose box is too wide is searched again in this many pieces


_GROUP = 8  # chunks searched together, so each step is one wide, vectorised block


_TIERS = (64, 256)  # candidate counts tried in turn; a chunk with more searches all nodes


_ANCHORS = 4  # nodes nearest a chunk's centre that bound its points' nearest-node distances


_NODE_PAD = 256  # node counts are padded to a multiple of this, so maps share programs


_MARGIN = 1e-5  # relative slack on the box test, far above float32 rounding of a distance


# Points searched at a time: the input is read, moved and cast to float32 one block at a time,
# so memory beyond the input and the two results stays bounded. 2^21 keeps the fused 7-Scenes
# cloud (1.09M points) in one block (docs/algorithm.md, "Nearest node of every point").
_BLOCK = 1 << 21


# Points ``assign_on_host`` queries at a time: its temporaries (the tree's float64 answers, the
# float32 gaps) cost about 150 bytes a point, 160 MB for the fused 7-Scenes cloud in one block,
# which made the QE report the peak of a `jaxgng fit` of that cloud (1.02 GB, against 0.86 GB
# for the fit); 2^17 points hold them to 20 MB, in the same time (2026-12-24, commit 9bad0e5,
# the 2-core CPU VM).
_HOST_BLOCK = 1 << 17


_HOST_CANDIDATES = 4  # nodes ``assign_on_host`` compares per point: ties of up to four


def assign(points, nodes) -> tuple[np.ndarray, np.ndarray]:
    """The nearest node of every point: which node each point belongs to.

    Args:
      points: f32[D, 3] or f32[D, 6] (only xyz is used), or an ``open3d.geometry.PointCloud``.
      nodes: f32[m, 3] or f32[m, 6] (only xyz is used), e.g. the nodes of
        ``jaxgng.export_graph``; m >= 1.

    Returns:
      index: i32[D] the exact nearest node of each point, ties to the lower index.
      distance: f32[D] the Euclidean distance to it (``quantization_error`` is its mean).

    The search is in float32. Nodes whose mean lies 256 m or more from the origin (a map of a
    survey, LiDAR or GIS cloud, whose ``export_graph`` nodes are float64) move points and nodes
    by the nodes' mean rounded to whole metres, in float64, before the cast
    (``jaxgng._util.origin``), so that far coordinates keep their detail; nearer ones are searched
    as they are. The points are searched in blocks of at most 2^21, each read, moved and cast
    alone, so memory beyond the input and the two results stays bounded whatever D; chunk
    counts are padded to size buckets, so clouds of similar sizes share the compiled programs.
    """
    return nearest_nodes(check_xyz(points, "points"), check_nodes(nodes, "nodes"))


def assign_on_host(points, nodes) -> tuple[np.ndarray, np.ndarray]:
    """``assign`` by a KD-tree on the host (scipy): no program to compile, for one-shot work.

    A new process's first ``assign`` compiles its programs (5.2 s for frame-000999, where this
    takes 0.3 s; 2026-12-24, commit 6c5cc00, the 2-core CPU VM), so the ``jaxgng fit`` command,
    which calls it once, uses this. Points and nodes are moved and cast as ``assign`` does;
    the tree gives each point its ``_HOST_CANDIDATES`` nearest nodes (in float64), and of those
    the one at the smallest float32 ``sum((p - w)^2)``, ties to the lower index, wins:
    ``assign``'s nodes (for every one of frame-000999's 293,525 points, and of the same cloud
    4,500 km from the origin), unless more than ``_HOST_CANDIDATES`` nodes lie within float32
    rounding of a point's nearest distance. The distances are within one float32 rounding of
    ``assign``'s (11 % of them differ in the last bit: XLA fuses the sum of squares into
    multiply-adds), so their mean is the quantization error to about 1e-7 of itself.

    Args and returns: as ``assign``.
    """
    from scipy.spatial import cKDTree  # here: scipy.spatial costs 0.5 s of `import jaxgng`

    points, nodes = check_xyz(points, "points"), check_nodes(nodes, "nodes")
    origin = choose_origin(nodes)
    nodes = shift(nodes, origin)
    tree = cKDTree(nodes.astype(np.float64))
    k = min(_HOST_CANDIDATES, len(nodes))
    n = len(points)
    index = np.empty(n, np.int32)
    distance = np.empty(n, np.float32)
    for start in range(0, n, _HOST_BLOCK):  # bounded memory
        block = shift(points[start : start + _HOST_BLOCK], origin)
        _, near = tree.query(block.astype(np.float64), k=k, workers=-1)
        near = near.reshape(len(block), k)
        gap = block[:, None, :] - nodes[near]  # float32, as the search computes it
        squared = (gap[..., 0] ** 2 + gap[..., 1] ** 2) + gap[..., 2] ** 2
        # the lowest squared distance; of nodes tied there the lowest index (the tree's order
        # among equals is its own)
        best = squared.min(axis=1)
        tied = np.where(squared == best[:, None], near, np.iinfo(near.dtype).max)
        index[start : start + _HOST_BLOCK] = tied.min(axis=1)
        distance[start : start + _HOST_BLOCK] = np.sqrt(best)
    return index, distance


def check_xyz(array, name: str) -> np.ndarray:
    """The xyz columns of ``array`` [N, 3 | 6]: f32[N, 3] C-contiguous, or f64[N, 3] (a view)
    for wider floats, which ``nearest_nodes`` moves and casts block by block; ValueError /
    TypeError naming the fix."""
    array = as_points(array)
    if isinstance(array, GNGState):
        raise TypeError(
            f"{name} is a GNGState; pass its nodes: nodes, edges = jaxgng.export_graph(state)"
        )
    if isinstance(array, (list, tuple)):
        array = np.asarray(array)
    if not hasattr(array, "shape") or not hasattr(array, "dtype"):
        raise TypeError(f"{name} must be a numpy or jax array; got {type(array).__name__}")
    array = np.asarray(array)
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f"{name} must be [N, 3] or [N, 6]; got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise TypeError(f"{name} must hold floats; got {array.dtype}")
    if array.dtype.itemsize > 4:
        xyz = np.asarray(array[:, :3], np.float64)
    else:
        xyz = np.ascontiguousarray(array[:, :3], dtype=np.float32)
    bad = 0
    for start in range(0, len(xyz), _BLOCK):  # (a [D, 3] mask of a large cloud is not small)
        block = xyz[start : start + _BLOCK]
        ok = np.isfinite(block) if block.dtype == np.float32 else np.abs(block) <= F32_MAX
        bad += int(np.count_nonzero(~ok.all(axis=1)))
    if bad:
        raise ValueError(
            f"{name} holds {bad} rows with NaN or Inf (or beyond float32's 3.4e38); drop those "
            "rows first"
        )
    return xyz


def check_nodes(nodes, name: str) -> np.ndarray:
    """``check_xyz`` for a map's nodes, which must not be empty."""
    xyz = check_xyz(nodes, name)
    if len(xyz) == 0:
        raise ValueError(f"{name} is empty: assigning points needs at least one node")
    return xyz


def nearest_nodes(points: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact nearest node of each point, for checked inputs (``check_xyz``).

    Both are moved by the nodes' origin (``origin.choose_origin``: None for nodes near the
    origin) in float64 and cast to float32, the points one block of at most ``_BLOCK`` at a
    time; each block is searched alone (the search is exact, so blocks change nothing).

    Args:
      points: f32[D, 3] or f64[D, 3], finite.
      nodes: f32[m, 3] or f64[m, 3], finite, m >= 1.

    Returns:
      index: i32[D] the nearest node, ties to the lower index.
      distance: f32[D] the Euclidean distance to it.
    """
    origin = choose_origin(nodes)
    nodes = shift(nodes, origin)
    n = len(points)
    index = np.empty(n, np.int32)
    distance = np.empty(n, np.float32)
    if n == 0:
        return index, distance
    size = -(-n // -(-n // _BLOCK))  # equal blocks: one size bucket for all of them
    for start in range(0, n, size):
        block = slice(start, start + size)
        index[block], distance[block] = _nearest_block(shift(points[block], origin), nodes)
    return index, distance


def _nearest_block(points: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``nearest_nodes`` of f32[D, 3] C-contiguous points (D >= 1) and f32[m, 3] nodes."""
    n, m = len(points), len(nodes)
    order = np.argsort(_curve_codes(points))
    # A chunk spans about _POINTS_PER_NODE nodes' share of the points: its box then holds a few
    # nodes, and its candidates are those and a ring around them (a 293k frame: 512 points;
    # a 1 cm frame of 60k points against 2000 nodes: 128, 3x faster than 512; 2026-12-15,
    # commit ed323d4, the 2-core CPU VM).
    size = next((c for c in _CHUNKS if c >= _POINTS_PER_NODE * n / m), _CHUNKS[-1])
    n_chunks = -(-n // size)
    ordered = np.empty((n_chunks * size, 3), np.float32)
    np.take(points, order, axis=0, out=ordered[:n])
    ordered[n:] = ordered[n - 1]  # padding repeats the last point: it cannot widen a box
    chunks = ordered.reshape(n_chunks, size, 3)
    nodes_pad = np.zeros((-(-m // _NODE_PAD) * _NODE_PAD, 3), np.float32)
    nodes_pad[:m] = nodes
    valid = np.arange(len(nodes_pad)) < m

    index = np.empty((n_chunks, size), np.int32)
    distance = np.empty((n_chunks, size), np.float32)
    tiers = [k for k in _TIERS if k < len(nodes_pad)]
    left = _search_tiers(chunks, np.arange(n_chunks), nodes_pad, valid, tiers, index, distance)
    if len(left):
        # A chunk whose box is wide (a point far from the rest, a fold of the curve): its
        # pieces of size / _PIECES points mostly are not, and search few candidates; what is
        # left searches all nodes.
        pieces = chunks[left].reshape(-1, size // _PIECES, 3)
        piece_index = np.empty(pieces.shape[:2], np.int32)
        piece_distance = np.empty(pieces.shape[:2], np.float32)
        _search_tiers(  # its last tier, all nodes, proves every piece
            pieces,
            np.arange(len(pieces)),
            nodes_pad,
            valid,
            tiers + [len(nodes_pad)],
            piece_index,
            piece_distance,
        )
        index[left] = piece_index.reshape(len(left), size)
        distance[left] = piece_distance.reshape(len(left), size)
    result_index = np.empty(n, np.int32)
    result_distance = np.empty(n, np.float32)
    result_index[order] = index.reshape(-1)[:n]
    result_distance[order] = distance.reshape(-1)[:n]
    return result_index, result_distance


def _search_tiers(chunks, todo, nodes, valid, tiers, index, distance) -> np.ndarray:
    """Search ``chunks[todo]`` tier by tier into ``index`` / ``distance``; the chunks left.

    Each tier searches the chunks the last one could not prove; a tier of all nodes proves all.
    """
    for candidates in tiers:
        got_index, got_distance, n_near = _search(chunks[todo], nodes, valid, candidates)
        done = n_near <= candidates
        index[todo[done]] = got_index[done]
        distance[todo[done]] = got_distance[done]
        todo = todo[~done]
        if not len(todo):
            break
    return todo


def _search(chunks: np.ndarray, nodes, valid, candidates: int):
    """Search ``chunks`` f32[c, P, 3] among up to ``candidates`` nodes each.

    The chunk count is padded to a size bucket of whole groups, so that few programs serve
    all sizes. Returns numpy index i32[c, P], distance f32[c, P] and the number of
    candidate nodes of each chunk i32[c] (the results of a chunk with more are not valid).
    """
    count = len(chunks)
    groups = bucket_length(-(-count // _GROUP))
    padded = np.empty((groups * _GROUP,) + chunks.shape[1:], np.float32)
    padded[:count] = chunks
    padded[count:] = chunks[-1]
    index, distance, n_near = _search_groups(
        padded.reshape(groups, _GROUP, *chunks.shape[1:]), nodes, valid, candidates
    )
    shape = (groups * _GROUP, chunks.shape[1])
    return (
        np.asarray(index).reshape(shape)[:count],
        np.asarray(distance).reshape(shape)[:count],
        np.asarray(n_near).reshape(-1)[:count],
    )


def _curve_codes(points: np.ndarray) -> np.ndarray:
    """u32[D]: Hilbert codes of the points on a 1024^3 grid over their bounding box.

    Computed by XLA in one fused pass over rows padded to a size bucket (the last point
    repeated, which moves no box), so clouds of similar sizes share the program.
    """
    n = len(points)
    padded = np.empty((bucket_length(n), 3), np.float32)
    padded[:n] = points
    padded[n:] = points[-1]
    return np.asarray(_hilbert_program(padded))[:n]


def _hilbert(xyz):
    return hilbert_codes(grid_cells(xyz))


_hilbert_program = StoredProgram(_hilbert, "hilbert_codes")


def _planes_squared(points: jax.Array, nodes: jax.Array) -> jax.Array:
    """f32[G, C, K] squared distances of f32[G, C, 3] points to f32[G, K, 3] nodes.

    One coordinate plane at a time: XLA fuses the sum into one loop, and the float32 value of
    each pair is the ``sum((p - w)^2)`` of a brute-force search, so distances agree bit for bit.
    """
    total = None
    for k in range(3):
        plane = (points[:, :, None, k] - nodes[:, None, :, k]) ** 2
        total = plane if total is None else total + plane
    return total


def near_boxes(low, high, node_planes, bound) -> jax.Array:
    """bool[G, M]: the nodes whose squared distance to each of G boxes is at most ``bound``.

    The squared distance to a box is a lower bound on the squared distance to any point in it,
    in float32 too (a coordinate's gap to the box never exceeds its difference to a point in
    it, and rounding is monotone); ``_MARGIN`` adds slack on top.

    Args:
      low, high: three f32[G] each, the boxes' corners per coordinate.
      node_planes: three f32[M], the nodes' x, y, z.
      bound: f32[G] squared distances.
    """
    gap = sum(
        jnp.maximum(
            jnp.maximum(
                low[k][:, None] - node_planes[k][None, :],
                node_planes[k][None, :] - high[k][:, None],
            ),
            0.0,
        )
        ** 2
        for k in range(3)
    )
    return gap <= (bound * (1.0 + _MARGIN))[:, None]


def _search_groups(groups, nodes, valid, candidates: int):
    """Nearest candidate node of every point of f32[g, G, C, 3], one group per step."""
    # The [G, M] work on one coordinate plane at a time: [G, M, 3] arrays with the 3 innermost
    # do not vectorise on XLA:CPU (1.6x slower over the fused cloud; 2026-12-15, commit
    # ed323d4, the 2-core CPU VM).
    node_planes = [nodes[:, k] for k in range(3)]
    planes = [plane[None, :] for plane in node_planes]

    def group(chunks):
        low, high = jnp.min(chunks, axis=1), jnp.max(chunks, axis=1)  # [G, 3]
        centre = 0.5 * (low + high)
        to_centre = sum((planes[k] - centre[:, k, None]) ** 2 for k in range(3))
        to_centre = jnp.where(valid[None, :], to_centre, jnp.inf)
        # The nodes nearest the box centre: each point's distance to the nearest of them bounds
        # its nearest-node distance, tighter than one anchor for the points off the centre.
        _, nearest = lax.top_k(-to_centre, _ANCHORS)
        to_anchor = _planes_squared(chunks, nodes[nearest])  # [G, C, _ANCHORS]
        to_anchor = jnp.where(valid[nearest][:, None, :], to_anchor, jnp.inf)  # m < _ANCHORS
        bound = jnp.max(jnp.min(to_anchor, axis=2), axis=1)
        # Squared distance from each node to each chunk's box: a lower bound on its distance
        # to any point of the chunk.
        near = valid[None, :] & near_boxes(
            [low[:, k] for k in range(3)], [high[:, k] for k in range(3)], node_planes, bound
        )
        n_near = jnp.sum(near, axis=1, dtype=jnp.int32)
        # The candidates' node ids are the tie-breaking values: the lowest-index tie wins.
        slots = jax.vmap(lambda row: jnp.nonzero(row, size=candidates, fill_value=0)[0])(near)
        dist = _planes_squared(chunks, nodes[slots])
        usable = jnp.arange(candidates, dtype=jnp.int32)[None, :] < n_near[:, None]
        dist = jnp.where(usable[:, None, :], dist, jnp.inf)
        best, index = lowest_id_at_min(dist, slots.astype(jnp.float32)[:, None, :])
        return index.astype(jnp.int32), jnp.sqrt(best), n_near

    return lax.map(group, groups)


_search_groups = StoredProgram(_search_groups, "search_groups", static_argnames=("candidates",))
