"""Local refinement (ICP variants, Open3D), the label-free verdict, and the result they fill.

Refinements: Generalized ICP then Colored ICP (``register``'s default), Colored ICP alone (the
paper), Generalized ICP alone, point-to-plane ICP. Colored ICP needs colour; on xyz-only points
the default keeps its geometric stage (Generalized ICP) and an explicit Colored ICP is refused
(``resolve_refinement``). The verdict (``judge``) uses no labels: fitness, inlier RMSE and
feature support under the final pose.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from jaxgng._util.open3d import open3d, open3d_threads
from jaxgng.registration.features import cloud_with_normals
from jaxgng.registration.inputs import (
    MIN_POINTS,
    check_pair,
    check_transform,
    check_viewpoint,
    has_color,
    node_spacing,
    transform_points,
)

REFINEMENTS = ("gicp_colored_icp", "colored_icp", "gicp", "point_to_plane")
REFINEMENT = "gicp_colored_icp"  # register's default (docs/registration.md: measurements)
STAGES = {
    "gicp_colored_icp": ("gicp", "colored_icp"),
    "colored_icp": ("colored_icp",),
    "gicp": ("gicp",),
    "point_to_plane": ("point_to_plane",),
}
# What the default refinement runs on xyz-only points: its stages without Colored ICP.
GEOMETRIC = {"gicp_colored_icp": "gicp", "gicp": "gicp", "point_to_plane": "point_to_plane"}

# Thresholds in units of the node spacing (docs/registration.md gives the measurements).
ICP_SCALES = (1.0,)  # ICP correspondence distances, coarse to fine
EVAL_DISTANCE = 1.0  # the distance at which fitness / RMSE are reported and judged
MIN_FITNESS = 0.30  # success needs at least this fraction of source nodes matched ...
MAX_RMSE = 0.70  # ... with an inlier RMSE of at most this many spacings (a sanity bound) ...
MIN_SUPPORT = 20  # ... and this many distinct target nodes confirmed by feature matches
LAMBDA_GEOMETRIC = 0.999  # Colored ICP's geometric weight (Open3D's 0.968 drifts on these maps)


@dataclasses.dataclass(frozen=True)
class RegistrationResult:
    """The outcome of ``register`` / ``register_hypotheses`` / ``refine_colored_icp``.

    Attributes:
      transform: f64[4, 4] rigid transform mapping source points into the target frame.
      fitness: fraction of source points with a target point within ``eval_distance``.
      inlier_rmse: RMSE (same units as the points) of those matched pairs.
      correspondences: number of matched source points at ``eval_distance``.
      success: the label-free verdict of ``judge``: ``fitness >= MIN_FITNESS``,
        ``inlier_rmse <= MAX_RMSE * spacing``, ``support >= MIN_SUPPORT``, finite transform.
      seconds: wall time per stage (``features``, ``global``, ``refine``, ``verify``, and
        ``downsample`` when the inputs were voxel-averaged first), plus ``total``.
      spacing: the node spacing all thresholds are scaled by (median nearest-node distance).
      eval_distance: the distance fitness / RMSE were measured at.
      method: the global method used (``"ransac"``, ``"open3d_ransac"``, ``"fgr"``, or ``"icp"``
        for ``refine_colored_icp``).
      global_transform: f64[4, 4] the global estimate before the refinement.
      global_inliers: feature correspondences consistent with the global estimate.
      support: feature correspondences (nearest features, source -> target) that the final
        transform maps within the RANSAC distance; None for ``refine_colored_icp``.
      iterations: RANSAC iterations run (0 for FGR / ICP only).
      refinement: the refinement that ran: one of ``REFINEMENTS`` (``"gicp"`` where the default
        met xyz-only points), or ``"none"`` (``refine=False``, or a non-finite global estimate).
      hypothesis: the rank of the global hypothesis among ``register_hypotheses``' (0: the
        best, which is the one ``register`` refines).
    """

    transform: np.ndarray
    fitness: float
    inlier_rmse: float
    correspondences: int
    success: bool
    seconds: dict
    spacing: float
    eval_distance: float
    method: str
    global_transform: np.ndarray
    global_inliers: int = 0
    support: int | None = None
    iterations: int = 0
    refinement: str = "none"
    hypothesis: int = 0


def check_refinement(refinement) -> None:
    if refinement not in REFINEMENTS:
        raise ValueError(f"refinement must be one of {REFINEMENTS}; got {refinement!r}")


def resolve_refinement(refinement: str, coloured: bool) -> str:
    """The refinement that runs on points with (``coloured``) or without colour.

    With colour it is ``refinement`` itself. Without, ``"gicp_colored_icp"`` runs its geometric
    stage alone (``"gicp"``), ``"gicp"`` / ``"point_to_plane"`` run as they are, and
    ``"colored_icp"`` raises a ValueError naming the geometric choices.
    """
    check_refinement(refinement)
    if coloured:
        return refinement
    if refinement not in GEOMETRIC:
        raise ValueError(
            f'refinement="{refinement}" needs colours, but the points are xyz-only [n, 3]; use '
            'refinement="gicp" or "point_to_plane" (geometric), or give xyz + rgb [n, 6] points'
        )
    return GEOMETRIC[refinement]


def refine_icp(
    source_cloud,
    target_cloud,
    init,
    distances,
    max_iterations,
    lambda_geometric,
    refinement="colored_icp",
):
    """The ``refinement`` ICP stages of two Open3D clouds (with normals), at each distance.

    Args:
      source_cloud, target_cloud: Open3D clouds with normals (and colours for Colored ICP).
      init: f64[4, 4] source -> target start.
      distances: correspondence distances, coarse to fine; every stage runs at each.
      max_iterations: ICP iterations per stage and distance.
      lambda_geometric: Colored ICP's weight of the geometric term.
      refinement: one of ``REFINEMENTS`` (already resolved for the points' colour).

    Returns:
      f64[4, 4]: the refined transform; a stage that finds fewer than 3 pairs or a non-finite
      pose is skipped.
    """
    o3d = open3d()
    reg = o3d.pipelines.registration
    criteria = reg.ICPConvergenceCriteria(
        relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=int(max_iterations)
    )
    transform = np.asarray(init, np.float64)
    for distance, stage in [(d, stage) for d in distances for stage in STAGES[refinement]]:
        try:
            if stage == "colored_icp":
                estimation = reg.TransformationEstimationForColoredICP(
                    lambda_geometric=float(lambda_geometric)
                )
                result = reg.registration_colored_icp(
                    source_cloud, target_cloud, float(distance), transform, estimation, criteria
                )
            elif stage == "gicp":
                result = reg.registration_generalized_icp(
                    source_cloud,
                    target_cloud,
                    float(distance),
                    transform,
                    reg.TransformationEstimationForGeneralizedICP(),
                    criteria,
                )
            else:
                result = reg.registration_icp(
                    source_cloud,
                    target_cloud,
                    float(distance),
                    transform,
                    reg.TransformationEstimationPointToPlane(),
                    criteria,
                )
        except RuntimeError:  # Open3D raises when no pair lies within `distance`: keep `init`
            continue
        candidate = np.asarray(result.transformation)
        if len(result.correspondence_set) >= MIN_POINTS and np.all(np.isfinite(candidate)):
            transform = candidate
    return transform


def evaluate(source, target, transform, distance: float) -> tuple[float, float, int]:
    """``(fitness, inlier_rmse, matched)`` of ``transform`` at ``distance`` (nearest target point).

    Args:
      source: f[n, >=3]; target: f[m, >=3]; transform: f64[4, 4] source -> target.
    """
    from scipy.spatial import cKDTree

    moved = transform_points(np.asarray(source)[:, :3], transform)
    nearest, _ = cKDTree(np.asarray(target, np.float64)[:, :3]).query(moved, k=1)
    inlier = nearest < distance
    matched = int(np.sum(inlier))
    rmse = float(np.sqrt(np.mean(nearest[inlier] ** 2))) if matched else 0.0
    return matched / len(moved), rmse, matched


def judge(
    fitness: float, inlier_rmse: float, spacing: float, support: int | None = None, transform=None
) -> bool:
    """The label-free verdict (docs/registration.md gives the measurements behind it).

    True when the final transform is finite, at least ``MIN_FITNESS`` of the source nodes have a
    target node within one spacing, their RMSE is at most ``MAX_RMSE`` spacings, and (when
    ``support`` is given) at least ``MIN_SUPPORT`` feature correspondences agree with it.
    """
    finite = transform is None or bool(np.all(np.isfinite(transform)))
    supported = support is None or support >= MIN_SUPPORT
    return bool(
        finite and supported and fitness >= MIN_FITNESS and inlier_rmse <= MAX_RMSE * spacing
    )


def count_support(source_xyz, target_xyz, pairs, transform, distance: float) -> int:
    """How many distinct target points the transform confirms through feature correspondences.

    A correspondence i64[k, 2] (source, target) confirms its target when the moved source point
    lies within ``distance`` of it. Counting distinct targets, not pairs, keeps a "hub" (one
    target feature that many source features match, as on large planes) from passing for support.
    """
    pairs = np.asarray(pairs, dtype=np.int64)
    moved = transform_points(np.asarray(source_xyz)[pairs[:, 0], :3], transform)[:, :3]
    gaps = np.linalg.norm(moved - np.asarray(target_xyz, np.float64)[pairs[:, 1], :3], axis=1)
    return int(len(np.unique(pairs[gaps < distance, 1])))


def refine_colored_icp(
    source,
    target,
    init,
    *,
    distance: float,
    max_iterations: int = 100,
    scales=(1.0,),
    lambda_geometric: float = LAMBDA_GEOMETRIC,
    normal_neighbours: int = 30,
    source_viewpoint=None,
    target_viewpoint=None,
    threads: int | None = 1,
    refinement: str | None = None,
) -> RegistrationResult:
    """Colored ICP (Park et al. 2017, Open3D) of two clouds or maps from ``init``.

    For refining a pose on merged multi-camera maps, or on the voxel clouds behind two maps.

    Args:
      source: f32[n, 6] xyz + rgb, or f32[n, 3] xyz only; target: f32[m, 6] (or [m, 3]).
      init: f64[4, 4] initial source -> target transform.
      distance: correspondence distance (same units as the points); also the distance at which
        the returned fitness / RMSE are measured.
      max_iterations: ICP iterations per scale.
      scales: multiples of ``distance`` run coarse to fine (e.g. ``(2.0, 1.0)``).
      normal_neighbours: nodes per normal (normals are estimated here).
      source_viewpoint, target_viewpoint: f[3] sensor positions the normals face.
      lambda_geometric: Colored ICP's weight of the geometric term (1 - weight of colour).
      threads: Open3D threads while it runs (1: bit-identical results; None: Open3D's default).
      refinement: None (default): ``"colored_icp"`` on coloured points, ``"gicp"`` on xyz-only
        ones; or one of ``REFINEMENTS`` (``"gicp_colored_icp"``: Generalized ICP, then Colored
        ICP from its pose; docs/registration.md gives what each measured).

    Returns:
      A ``RegistrationResult`` (``method="icp"``); ``spacing`` is the larger median nearest-point
      distance of the two inputs, ``success`` is ``judge`` at ``eval_distance=distance``, and
      ``refinement`` says which refinement ran.
    """
    source, target = check_pair(source, target)
    init = check_transform(init)
    coloured = has_color(source)
    refinement = resolve_refinement(refinement or ("colored_icp" if coloured else "gicp"), coloured)
    if not (isinstance(distance, (int, float)) and math.isfinite(distance) and distance > 0):
        raise ValueError(f"distance must be a positive number; got {distance!r}")
    viewpoints = (
        check_viewpoint(source_viewpoint, "source_viewpoint"),
        check_viewpoint(target_viewpoint, "target_viewpoint"),
    )
    with open3d_threads(threads):
        start = time.perf_counter()
        clouds = [
            cloud_with_normals(points, normal_neighbours, viewpoint)
            for points, viewpoint in zip((source, target), viewpoints)
        ]
        transform = refine_icp(
            *clouds,
            init,
            [distance * s for s in scales],
            max_iterations,
            lambda_geometric,
            refinement,
        )
        refined = time.perf_counter()
        spacing = max(node_spacing(source), node_spacing(target))
        fitness, rmse, matched = evaluate(source, target, transform, distance)
        end = time.perf_counter()
        return RegistrationResult(
            transform=transform,
            fitness=fitness,
            inlier_rmse=rmse,
            correspondences=matched,
            success=judge(fitness, rmse, distance / EVAL_DISTANCE, transform=transform),
            seconds={"refine": refined - start, "verify": end - refined, "total": end - start},
            spacing=spacing,
            eval_distance=float(distance),
            method="icp",
            global_transform=init,
            refinement=refinement,
        )
