"""The walkable area of a topological map (section 5.6, Fig. 20): the floor a robot can drive on.

A node is walkable when its surface normal is along "up" (gravity reversed), it lies in the
lowest height band that holds a real horizontal surface, and it belongs to a connected component
of such nodes (through the map's own edges) that is large enough. Table tops, seats and shelves
are horizontal too but sit above the floor band; isolated specks of floor are dropped by size.
``floor_frame`` turns the floor found into a gravity-aligned world frame (z up, origin on the
floor under a camera).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgng._util.open3d import open3d


@dataclasses.dataclass(frozen=True)
class WalkableArea:
    """The walkable part of a map.

    Attributes:
      mask: bool[m] which nodes of the map are walkable.
      nodes: f32[w, F] the walkable nodes (``map_nodes[mask]``).
      edges: i32[e, 2] the map's edges between walkable nodes, re-indexed into ``nodes``.
      area: the walkable area in m^2 (the floor covered by the walkable subgraph, see
        ``walkable_area``).
      up: f64[3] the unit up vector used.
      floor_height: height of the floor band's centre along ``up``, in metres.
      components: number of connected floor components kept.
    """

    mask: np.ndarray
    nodes: np.ndarray
    edges: np.ndarray
    area: float
    up: np.ndarray
    floor_height: float
    components: int


def walkable_area(
    nodes,
    edges,
    *,
    up=None,
    gravity=None,
    max_tilt_deg: float = 25.0,
    band: float = 0.08,
    min_area: float = 0.25,
    normal_neighbours: int = 10,
) -> WalkableArea:
    """The floor nodes and edges of a map, and the floor area they cover.

    Args:
      nodes: f32[m, 3 | 6] map nodes (xyz first), e.g. ``MultiViewResult.merged_nodes``.
      edges: i32[k, 2] the map's undirected edges (indices into ``nodes``).
      up: f[3] the up direction in the map's frame; or give ``gravity`` (pointing down, as in
        7-Scenes' ``gravity-direction.txt``); with neither, up is the normal of the dominant
        plane (Open3D RANSAC plane fit), turned so that most of the map lies above it.
      gravity: f[3] the gravity direction (up = -gravity).
      max_tilt_deg: largest angle between a node's normal and up for a drivable surface.
      band: thickness in metres of the floor's height band (sensor noise plus unevenness).
      min_area: connected floor pieces smaller than this (m^2) are dropped.
      normal_neighbours: nodes used for each node's PCA normal (fewer than the paper's 30 for
        registration, so that floor nodes next to a wall keep a vertical normal).

    Returns:
      A ``WalkableArea``. The area is the union of the walkable subgraph's triangles, widened by
      half the median edge length (the share of floor each boundary node stands for), measured
      on the floor plane with a raster of a fifth of the median edge length.

    Raises:
      ValueError: bad shapes, indices out of range, a zero up vector, or too few nodes.
    """
    xyz, edges = _check_map(nodes, edges)
    m = len(xyz)
    if m < 4:
        raise ValueError(f"walkable_area needs a map of at least 4 nodes; got {m}")
    if up is not None and gravity is not None:
        raise ValueError("give up or gravity, not both")
    if gravity is not None:
        up = -_unit(gravity, "gravity")
    elif up is not None:
        up = _unit(up, "up")
    else:
        up = estimate_up(xyz)

    normals = _pca_normals(xyz, min(normal_neighbours, m))
    flat = np.abs(normals @ up) >= np.cos(np.deg2rad(max_tilt_deg))
    height = xyz @ up
    floor = _floor_height(height[flat], band)
    mask = np.zeros(m, bool)
    n_components = 0
    if floor is not None:
        candidate = flat & (np.abs(height - floor) <= band / 2)
        mask, n_components = _large_components(xyz, edges, candidate, up, min_area)
    sub_nodes, sub_edges = _subgraph(np.asarray(nodes, np.float32), edges, mask)
    area = _covered_area(xyz[mask], sub_edges, up) if mask.any() else 0.0
    return WalkableArea(
        mask=mask,
        nodes=sub_nodes,
        edges=sub_edges,
        area=float(area),
        up=up,
        floor_height=float(floor) if floor is not None else float("nan"),
        components=n_components,
    )


def floor_frame(up, floor_height: float, *, camera=None) -> np.ndarray:
    """A gravity-aligned world frame on the floor: f64[4, 4] map frame -> world.

    The world's z is ``up``; its origin is the point of the floor plane (``x . up =
    floor_height``) under the camera's centre; its x is the camera's view direction (its z
    axis) laid on the floor, or the camera's right (x axis) when it looks straight up or down;
    y = z x x (left of the view, as ROS's REP 103 has it). Heights in the world frame are
    heights above the floor.

    Args:
      up: f[3] the up direction in the map's frame (``WalkableArea.up``).
      floor_height: the floor's height along ``up`` (``WalkableArea.floor_height``), metres.
      camera: f64[4, 4] camera -> map frame of the camera under which the origin lies (default:
        the identity, the reference camera of a ``MultiViewResult``).

    Returns:
      f64[4, 4] ``W`` with ``X_world = W @ X_map``.
    """
    up = _unit(up, "up")
    try:
        height = float(floor_height)
    except (TypeError, ValueError):
        height = float("nan")
    if isinstance(floor_height, bool) or not np.isfinite(height):
        raise ValueError(
            f"floor_height must be a finite number of metres; got {floor_height} (no floor "
            "found: the walkable area holds no node)"
        )
    camera = np.eye(4) if camera is None else np.asarray(camera, np.float64)
    if camera.shape != (4, 4) or not np.all(np.isfinite(camera)):
        raise ValueError(f"camera must be a finite f64[4, 4] pose; got shape {camera.shape}")
    centre = camera[:3, 3]
    origin = centre - (centre @ up - height) * up
    forward = camera[:3, 2] - (camera[:3, 2] @ up) * up
    if np.linalg.norm(forward) < 1e-6:  # looking straight down (or up): use its right
        forward = camera[:3, 0] - (camera[:3, 0] @ up) * up
    x = forward / np.linalg.norm(forward)
    axes = np.stack([x, np.cross(up, x), up])  # rows: the world's axes in the map frame
    world = np.eye(4)
    world[:3, :3] = axes
    world[:3, 3] = -axes @ origin
    return world


def estimate_up(xyz, *, threshold: float = 0.03, seed: int = 0) -> np.ndarray:
    """Up as the normal of the dominant plane, oriented so most points lie above it.

    Args:
      xyz: f[m, 3] points or nodes.
      threshold: plane inlier distance in metres.
      seed: seed of Open3D's RANSAC plane fit.

    Returns:
      f64[3] a unit vector. It is the floor's normal when the floor is the largest plane in view
      (typical for a room); pass ``up`` or ``gravity`` explicitly otherwise.
    """

    o3d = open3d()
    xyz = np.asarray(xyz, np.float64)
    o3d.utility.random.seed(int(seed))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    plane, _ = cloud.segment_plane(threshold, 3, 1000)
    normal = np.asarray(plane[:3], np.float64)
    normal /= np.linalg.norm(normal)
    offsets = xyz @ normal + plane[3]
    return normal if np.median(offsets) >= 0 else -normal


# --- helpers ---------------------------------------------------------------------------------


def _check_map(nodes, edges):
    nodes = np.asarray(nodes)
    if nodes.ndim != 2 or nodes.shape[1] not in (3, 6):
        raise ValueError(f"nodes must be [m, 3] or [m, 6]; got shape {nodes.shape}")
    if not np.issubdtype(nodes.dtype, np.floating):
        raise TypeError(f"nodes must hold floats; got {nodes.dtype}")
    xyz = nodes[:, :3].astype(np.float64)
    if not np.isfinite(xyz).all():
        raise ValueError("nodes hold NaN or Inf")
    edges = np.asarray(edges)
    if edges.size == 0:
        edges = np.zeros((0, 2), np.int64)
    if edges.ndim != 2 or edges.shape[1] != 2 or not np.issubdtype(edges.dtype, np.integer):
        raise ValueError(f"edges must be integer [k, 2]; got {edges.dtype}{list(edges.shape)}")
    if len(edges) and (edges.min() < 0 or edges.max() >= len(xyz)):
        raise ValueError(f"edges index nodes outside 0..{len(xyz) - 1}")
    return xyz, edges.astype(np.int64)


def _unit(vector, name):
    vector = np.asarray(vector, np.float64).reshape(-1)
    if vector.shape != (3,) or not np.isfinite(vector).all() or np.linalg.norm(vector) < 1e-12:
        raise ValueError(f"{name} must be a finite, non-zero 3-vector; got {vector}")
    return vector / np.linalg.norm(vector)


def _pca_normals(xyz, k):
    """f64[m, 3] unit normals: the least-variance axis of each node's k nearest nodes."""
    from scipy.spatial import cKDTree

    _, neighbours = cKDTree(xyz).query(xyz, k=k)
    local = xyz[neighbours]  # [m, k, 3]
    local = local - local.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", local, local)
    _, vectors = np.linalg.eigh(cov)  # ascending eigenvalues
    return vectors[:, :, 0]


def _floor_height(heights, band):
    """Centre of the lowest height band holding a real horizontal surface, or None.

    "Real" means at least a fifth of the nodes of the fullest band: this skips a few stray
    low nodes (noise below the floor) without needing an absolute count.
    """
    if len(heights) == 0:
        return None
    heights = np.sort(heights)
    # nodes within [h, h + band] for every starting node h
    counts = np.searchsorted(heights, heights + band, side="right") - np.arange(len(heights))
    real = counts >= max(3, 0.2 * counts.max())
    first = int(np.argmax(real))
    low = heights[first]
    in_band = heights[(heights >= low) & (heights <= low + band)]
    return float(np.median(in_band))


def _plane_basis(up):
    helper = np.array([1.0, 0, 0]) if abs(up[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(up, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(up, u)])  # [2, 3]


def _large_components(xyz, edges, candidate, up, min_area):
    """Candidate nodes in edge-connected components covering at least ``min_area``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(xyz)
    keep_edges = edges[candidate[edges[:, 0]] & candidate[edges[:, 1]]]
    graph = coo_matrix(
        (np.ones(len(keep_edges)), (keep_edges[:, 0], keep_edges[:, 1])), shape=(m, m)
    )
    _, labels = connected_components(graph, directed=False)
    mask = np.zeros(m, bool)
    kept = 0
    for label in np.unique(labels[candidate]):
        members = candidate & (labels == label)
        if members.sum() < 3:
            continue
        sub_nodes, sub_edges = _subgraph(xyz, edges, members)
        if _covered_area(sub_nodes, sub_edges, up) >= min_area:
            mask |= members
            kept += 1
    return mask, kept


def _subgraph(nodes, edges, mask):
    index = np.full(len(nodes), -1, np.int64)
    index[mask] = np.arange(int(mask.sum()))
    inside = edges[mask[edges[:, 0]] & mask[edges[:, 1]]]
    return nodes[mask], index[inside].astype(np.int32).reshape(-1, 2)


def _covered_area(xyz, edges, up):
    """Floor area (m^2) covered by the subgraph's edges widened by half the median edge length.

    A map's edges join neighbouring nodes (competitive Hebbian learning), so the widened edges
    cover the triangles between them (a triangle's inradius is below 0.29 of its longest side)
    and the strip of floor each boundary node stands for, but not a real hole such as the
    footprint of a box: there no edges cross.
    """
    from scipy.ndimage import binary_dilation

    if len(edges) == 0:
        return 0.0
    flat = xyz @ _plane_basis(up).T  # [w, 2]
    a, b = flat[edges[:, 0]], flat[edges[:, 1]]
    lengths = np.linalg.norm(b - a, axis=1)
    radius = 0.5 * float(np.median(lengths))
    if radius <= 0:
        return 0.0
    cell = radius / 4
    # sample every edge every cell, then mark the cells within the radius of a sample
    steps = np.ceil(lengths / cell).astype(int) + 1
    owner = np.repeat(np.arange(len(edges)), steps)
    t = (np.arange(len(owner)) - np.repeat(np.cumsum(steps) - steps, steps)) / np.repeat(
        np.maximum(steps - 1, 1), steps
    )
    samples = a[owner] + t[:, None] * (b - a)[owner]
    pad = int(np.ceil(radius / cell)) + 2
    low = samples.min(axis=0)
    index = np.floor((samples - low) / cell).astype(int) + pad
    image = np.zeros(index.max(axis=0) + pad + 1, bool)
    image[index[:, 0], index[:, 1]] = True
    span = np.arange(-pad, pad + 1) * cell
    disc = (span[:, None] ** 2 + span[None, :] ** 2) <= radius**2
    return float(binary_dilation(image, structure=disc).sum()) * cell * cell
