"""A node graph as Open3D geometry (``jaxgng.to_open3d``), for Open3D's viewer."""

from __future__ import annotations

import numpy as np

from jaxgng._util.open3d import open3d
from jaxgng.analysis.segments import check_map, clusters, segment_colors


def to_open3d(nodes, edges, *, color: str = "auto"):
    """A map as Open3D geometry for its viewer: ``(LineSet, PointCloud)`` of edges and nodes.

    Args:
      nodes: f32[m, 3] or f32[m, 6] (xyz + rgb in [0, 1]), e.g. from ``jaxgng.export_graph``.
      edges: i32[k, 2] node index pairs.
      color: ``"rgb"`` (the nodes' colours; each edge the mean of its two nodes'),
        ``"segments"`` (one colour per connected component, ``jaxgng.clusters``), or
        ``"auto"``: rgb when the nodes have colours, else segments.

    Returns:
      ``open3d.geometry.LineSet`` and ``open3d.geometry.PointCloud``, both coloured; e.g.
      ``open3d.visualization.draw_geometries(list(jaxgng.to_open3d(nodes, edges)))``.
    """

    nodes, edges = check_map(nodes, edges)
    if color not in ("auto", "rgb", "segments"):
        raise ValueError(f'color must be "auto", "rgb" or "segments"; got {color!r}')
    if color == "rgb" and nodes.shape[1] != 6:
        raise ValueError('color="rgb" needs nodes with colours [m, 6]; use color="segments"')
    if color == "segments" or (color == "auto" and nodes.shape[1] != 6):
        node_colors = segment_colors(clusters(nodes, edges))
    else:
        node_colors = np.clip(nodes[:, 3:6], 0.0, 1.0)
    o3d = open3d()
    xyz = o3d.utility.Vector3dVector(nodes[:, :3].astype(np.float64))
    cloud = o3d.geometry.PointCloud(xyz)
    cloud.colors = o3d.utility.Vector3dVector(node_colors.astype(np.float64))
    lines = o3d.geometry.LineSet(xyz, o3d.utility.Vector2iVector(edges.astype(np.int32)))
    if len(edges):
        edge_colors = 0.5 * (node_colors[edges[:, 0]] + node_colors[edges[:, 1]])
        lines.colors = o3d.utility.Vector3dVector(edge_colors.astype(np.float64))
    return lines, cloud
