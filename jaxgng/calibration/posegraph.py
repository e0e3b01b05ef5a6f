"""Pose-graph optimisation and camera-by-camera dense refinement (beyond the paper).

``optimise_pose_graph`` runs Open3D's global optimisation over camera-level constraints (the
greedy merges trusted, the other registrations prunable; docs/multiview.md gives the measured
choices). ``refine_dense`` is Colored ICP of each camera's cloud against all the others
(``final_icp``, and the ground-truth floor of Table 7).
"""

from __future__ import annotations

import numpy as np

from jaxgng._util.geometry import move, spacing
from jaxgng._util.open3d import open3d
from jaxgng.registration import evaluate, open3d_threads, refine_colored_icp


def refine_dense(
    clouds, poses, *, distance_factor: float = 1.5, sweeps: int = 1, reference: int = 0
) -> list:
    """Fine-tune camera poses with Colored ICP of each camera's cloud against all the others.

    Args:
      clouds: per camera f32[D_c, 6] (or [D_c, 3]) in its own frame, e.g. voxel-averaged.
      poses: per camera f64[4, 4] camera -> reference, or None (left out, and not a target).
      distance_factor: the ICP correspondence distance in spacings of the clouds.
      sweeps: passes over the cameras (1 is usually enough after the map-level ICP).
      reference: the camera whose pose stays the identity.

    Returns:
      The refined poses (the reference camera stays the identity). A refinement that lowers
      the fitness of a camera against the others is not taken.
    """

    poses = [None if p is None else np.asarray(p, np.float64) for p in poses]
    placed = [c for c, p in enumerate(poses) if p is not None]
    if len(placed) < 2 or poses[reference] is None:
        return poses
    gap = max(spacing(np.asarray(clouds[c])[:, :3]) for c in placed)
    distance = distance_factor * gap
    for _ in range(sweeps):
        for c in placed:
            if c == reference:
                continue
            others = np.concatenate([move(clouds[o], poses[o]) for o in placed if o != c])
            before, _, _ = evaluate(clouds[c], others, poses[c], distance)
            refined = refine_colored_icp(
                clouds[c], others, poses[c], distance=distance, scales=(2.0, 1.0)
            )
            if np.all(np.isfinite(refined.transform)) and refined.fitness >= before:
                poses[c] = np.asarray(refined.transform, np.float64)
    return poses


def optimise_pose_graph(
    poses,
    edges,
    *,
    reference: int = 0,
    edge_prune_threshold: float = 0.25,
    threads: int | None = 1,
):
    """Open3D pose-graph global optimisation (Levenberg-Marquardt with line processes).

    Args:
      poses: per camera an f64[4, 4] camera -> reference initial pose, or None (left out).
      edges: ``(source, target, T, trusted, source_points, target_points)``: ``T`` maps source
        points into the target frame; ``trusted`` edges are never pruned; the points (f[n, >=3],
        each in its own camera's frame) set the edge's information matrix.
      reference: the camera whose pose stays the identity.
      edge_prune_threshold: untrusted edges whose line-process weight falls below this are
        dropped (Open3D's default 0.25).
      threads: Open3D threads while it runs (1: bit-identical results; None: Open3D's default,
        whose parallel sums in the information matrices change the last bits run to run).

    Returns:
      A list like ``poses``: the optimised camera -> reference poses (None stays None).
    """

    with open3d_threads(threads):
        return _optimise_pose_graph(poses, edges, reference, edge_prune_threshold)


def _optimise_pose_graph(poses, edges, reference, edge_prune_threshold):
    o3d = open3d()
    reg = o3d.pipelines.registration
    cams = [c for c, p in enumerate(poses) if p is not None]
    if len(cams) < 2 or poses[reference] is None:
        return list(poses)
    index = {c: i for i, c in enumerate(cams)}
    graph = reg.PoseGraph()
    for c in cams:
        graph.nodes.append(reg.PoseGraphNode(np.asarray(poses[c], np.float64)))
    distances = []
    for s, t, transform, trusted, source_points, target_points in edges:
        if s not in index or t not in index:
            continue
        source = o3d.geometry.PointCloud(
            o3d.utility.Vector3dVector(np.asarray(source_points, np.float64)[:, :3])
        )
        target = o3d.geometry.PointCloud(
            o3d.utility.Vector3dVector(np.asarray(target_points, np.float64)[:, :3])
        )
        gap = spacing(np.asarray(target_points)[:, :3])
        distances.append(gap)
        # Open3D's edge residual is a perturbation in the source frame (inv(T) inv(P_t) P_s),
        # but its information helper sums over target points in the target frame; with the
        # roles swapped (target moved by inv(T) onto the source) it sums over source points,
        # the frame the residual lives in. The two agree only when T is near the identity.
        information = reg.get_information_matrix_from_point_clouds(
            target,
            source,
            1.5 * gap,
            np.linalg.inv(np.asarray(transform, np.float64)),
        )
        graph.edges.append(
            reg.PoseGraphEdge(
                index[s],
                index[t],
                np.asarray(transform, np.float64),
                information,
                uncertain=not trusted,
            )
        )
    option = reg.GlobalOptimizationOption(
        max_correspondence_distance=1.5 * float(np.median(distances)) if distances else 0.05,
        edge_prune_threshold=edge_prune_threshold,
        reference_node=index[reference],
    )
    reg.global_optimization(
        graph,
        reg.GlobalOptimizationLevenbergMarquardt(),
        reg.GlobalOptimizationConvergenceCriteria(),
        option,
    )
    ref = np.linalg.inv(np.asarray(graph.nodes[index[reference]].pose))
    out = list(poses)
    for c in cams:
        out[c] = ref @ np.asarray(graph.nodes[index[c]].pose)
    out[reference] = np.eye(4)
    return out
