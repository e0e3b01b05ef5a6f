"""Registration of two coloured maps (section 4.1): normals, FPFH + colour, RANSAC, ICP.

The one module of the registration layer that uses Open3D (loaded lazily, through
``jaxgng._open3d.open3d()``, so ``import jaxgng`` never needs it).

Pipeline (``register``), for a source and a target map of xyz + rgb nodes:

1. ``spacing``: the map's own node spacing, the median distance from a node to its nearest other
   node, taken as the larger of the two maps' values. Every distance threshold is a multiple of
   it (the paper's fixed 0.01 m fits 1 cm voxels, not 2000-node maps whose nodes lie several
   cm apart). See docs/registration.md for the rule and the measurements behind the factors.
2. Normals from the 30 nearest nodes (covariance, smallest eigenvector; Open3D), oriented
   towards the sensor (``*_viewpoint``, the origin of a camera frame by default); FPFH from the 50
   nearest nodes, with the node colour appended (scaled by ``color_weight``).
3. Global registration: ``method="ransac"`` (our own seeded RANSAC on feature correspondences:
   3-point samples, edge-length checker at 0.9 similarity, distance checker, up to 100,000
   iterations with a confidence stop, then a refit on the inliers; bit-identical for a seed on any
   thread count), ``"open3d_ransac"`` (Open3D's RANSAC, run on one thread with Open3D's random
   seed set, which makes it reproducible) or ``"fgr"`` (Open3D's Fast Global Registration on the
   same features).
4. Refinement on the nodes (or on the clouds given in ``refine_on``), up to 100 iterations per
   stage and scale: by default Generalized ICP, whose result hardly depends on where the global
   stage landed, then the paper's Colored ICP from that pose (``refinement=``; measured in
   docs/registration.md).
5. A label-free verdict (``judge``): ``success`` when the fitness (the fraction of source nodes
   within one spacing of a target node), the inlier RMSE (in spacings) and the support (distinct
   target nodes confirmed by feature matches under the final pose) pass fixed thresholds.

Open3D runs on one thread during a call by default (``threads=1``): its parallel reductions
otherwise change the last bits of the result from run to run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time

import numpy as np

from jaxgng._open3d import as_points, open3d

METHODS = ("ransac", "open3d_ransac", "fgr")
# Local refinements (Open3D): Generalized ICP then Colored ICP (the default of ``register``),
# Colored ICP alone (the paper), Generalized ICP alone, point-to-plane ICP.
REFINEMENTS = ("gicp_colored_icp", "colored_icp", "gicp", "point_to_plane")
REFINEMENT = "gicp_colored_icp"  # register's default (docs/registration.md: measurements)
_STAGES = {
    "gicp_colored_icp": ("gicp", "colored_icp"),
    "colored_icp": ("colored_icp",),
    "gicp": ("gicp",),
    "point_to_plane": ("point_to_plane",),
}

# Thresholds in units of the node spacing (docs/registration.md gives the measurements).
RANSAC_DISTANCE = 1.5  # inlier distance of a correspondence in RANSAC / FGR
ICP_SCALES = (1.0,)  # Colored ICP correspondence distances, coarse to fine
EVAL_DISTANCE = 1.0  # the distance at which fitness / RMSE are reported and judged
MIN_FITNESS = 0.30  # success needs at least this fraction of source nodes matched ...
MAX_RMSE = 0.70  # ... with an inlier RMSE of at most this many spacings (a sanity bound) ...
MIN_SUPPORT = 20  # ... and this many distinct target nodes confirmed by feature matches
MIN_POINTS = 3  # a 3-point RANSAC sample
LAMBDA_GEOMETRIC = 0.999  # Colored ICP's geometric weight (Open3D's 0.968 drifts on these maps)


@dataclasses.dataclass(frozen=True)
class RegistrationResult:
    """The outcome of ``register`` / ``register_voxel`` / ``refine_colored_icp``.

    Attributes:
      transform: f64[4, 4] rigid transform mapping source points into the target frame.
      fitness: fraction of source points with a target point within ``eval_distance``.
      inlier_rmse: RMSE (same units as the points) of those matched pairs.
      correspondences: number of matched source points at ``eval_distance``.
      success: the label-free verdict of ``judge``: ``fitness >= MIN_FITNESS``,
        ``inlier_rmse <= MAX_RMSE * spacing``, ``support >= MIN_SUPPORT``, finite transform.
      seconds: wall time per stage (``features``, ``global``, ``refine``, ``verify``, and
        ``downsample`` for the voxel pipeline), plus ``total``.
      spacing: the node spacing all thresholds are scaled by (median nearest-node distance).
      eval_distance: the distance fitness / RMSE were measured at.
      method: the global method used (``"ransac"``, ``"open3d_ransac"``, ``"fgr"``, or ``"icp"``
        for ``refine_colored_icp``).
      global_transform: f64[4, 4] the global estimate before the refinement.
      global_inliers: feature correspondences consistent with the global estimate.
      support: feature correspondences (nearest features, source -> target) that the final
        transform maps within the RANSAC distance; None for ``refine_colored_icp``.
      iterations: RANSAC iterations run (0 for FGR / ICP only).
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


# ---------------------------------------------------------------------------------------------
# input checks and small helpers


def check_cloud(points, name: str = "points", *, min_points: int = MIN_POINTS) -> np.ndarray:
    """``points`` as f64[n, 6] (xyz + rgb in [0, 1]); ValueError / TypeError naming the fix.

    An ``open3d.geometry.PointCloud`` is taken with its colours (one without colours is refused
    below, as an xyz array is).
    """
    points = as_points(points)
    try:
        array = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a numeric array f32[n, 6]; got {type(points)}") from error
    if array.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array [n, 6] (xyz + rgb); got shape {array.shape}")
    if array.shape[1] == 3:
        raise ValueError(
            f"{name} has no colours (shape {array.shape}): registration needs xyz + rgb [n, 6] "
            "for the colour features and Colored ICP; append rgb in [0, 1]"
        )
    if array.shape[1] != 6:
        raise ValueError(f"{name} must be [n, 6] (xyz + rgb in [0, 1]); got shape {array.shape}")
    if len(array) < min_points:
        raise ValueError(
            f"{name} has {len(array)} points; registration needs at least {min_points} "
            "(a 3-point RANSAC sample); fit a larger map"
        )
    if not np.all(np.isfinite(array)):
        bad = int(np.sum(~np.all(np.isfinite(array), axis=1)))
        raise ValueError(f"{name} has {bad} rows with NaN or Inf; drop them before registering")
    colours = array[:, 3:]
    if colours.min() < 0.0 or colours.max() > 1.0:
        raise ValueError(
            f"{name} colours must lie in [0, 1]; got [{colours.min():g}, {colours.max():g}] "
            "(divide 8-bit colours by 255)"
        )
    return array


def _check_pair(source, target, min_points: int = MIN_POINTS):
    source_shape = np.shape(source)
    target_shape = np.shape(target)
    if len(source_shape) == 2 and len(target_shape) == 2 and source_shape[1] != target_shape[1]:
        raise ValueError(
            f"source and target must have the same width (xyz + rgb = 6); got source "
            f"[n, {source_shape[1]}] and target [m, {target_shape[1]}]"
        )
    return (
        check_cloud(source, "source", min_points=min_points),
        check_cloud(target, "target", min_points=min_points),
    )


def _check_transform(init, name="init") -> np.ndarray:
    matrix = np.asarray(init, dtype=np.float64)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{name} must be a finite 4x4 matrix; got shape {matrix.shape}")
    return matrix


def _viewpoint(viewpoint, name) -> np.ndarray:
    point = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be a finite xyz point [3]; got {viewpoint!r}")
    return point


@contextlib.contextmanager
def open3d_threads(threads: int | None):
    """Run a block with Open3D limited to ``threads`` OpenMP threads (None: leave it as is).

    Open3D's parallel reductions (normals, Colored ICP) and its RANSAC sampler make results
    depend on thread timing; one thread makes them bit-identical run to run. The setting is
    process-wide while the block runs, and restored afterwards.
    """
    if threads is None:
        yield
        return
    if not (isinstance(threads, (int, np.integer)) and threads >= 1):
        raise ValueError(f"threads must be a positive integer or None; got {threads!r}")
    o3d = open3d()
    previous = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(int(threads))
    try:
        yield
    finally:
        o3d.utility.set_max_threads(previous)


def to_point_cloud(points, normals=None):
    """An Open3D PointCloud from f64[n, 6] xyz + rgb (and optional f64[n, 3] normals)."""
    o3d = open3d()
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points[:, :3], np.float64))
    cloud.colors = o3d.utility.Vector3dVector(np.ascontiguousarray(points[:, 3:6], np.float64))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, np.float64))
    return cloud


def node_spacing(points) -> float:
    """The median distance from a point to its nearest other point (f[n, >=3] input)."""
    from scipy.spatial import cKDTree

    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    distances, _ = cKDTree(xyz).query(xyz, k=2)
    spacing = float(np.median(distances[:, 1]))
    if not spacing > 0.0:
        raise ValueError(
            "the points have zero spacing (over half of them are duplicates); "
            "deduplicate or voxel-downsample them first"
        )
    return spacing


def transform_points(points, transform) -> np.ndarray:
    """f64[n, F]: the xyz columns moved by the 4x4 ``transform``; other columns kept."""
    points = np.asarray(points, dtype=np.float64)
    transform = np.asarray(transform, dtype=np.float64)
    moved = points.copy()
    moved[:, :3] = points[:, :3] @ transform[:3, :3].T + transform[:3, 3]
    return moved


def voxel_downsample(points, voxel_size: float = 0.01) -> np.ndarray:
    """f32[k, 6]: the voxel means of an xyz + rgb cloud (the paper's 0.01 m).

    ``jaxgng.baselines.voxel_downsample`` after the colour and finiteness checks of this module.
    """
    from jaxgng.baselines.downsample import voxel_downsample as downsample

    return downsample(check_cloud(points, "points"), voxel_size)


def remove_outliers(points, *, neighbours: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """f32[k, 6]: the cloud without Open3D's statistical outliers (e.g. flying depth pixels)."""
    cloud = to_point_cloud(check_cloud(points, "points"))
    _, kept = cloud.remove_statistical_outlier(nb_neighbors=int(neighbours), std_ratio=std_ratio)
    return np.asarray(points, dtype=np.float32)[np.asarray(kept, dtype=np.int64)]


# ---------------------------------------------------------------------------------------------
# features


def estimate_normals_and_features(
    points,
    *,
    normal_neighbours: int = 30,
    feature_neighbours: int = 50,
    color_weight: float = 0.0,
    viewpoint=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Node normals and FPFH + colour features (section 4.1).

    Args:
      points: f32[n, 6] nodes (xyz + rgb in [0, 1]).
      normal_neighbours: nodes in each normal's covariance (30 in the paper).
      feature_neighbours: nodes in each FPFH (50 in the paper).
      color_weight: factor on the appended rgb (FPFH bins sum to 100 per sub-histogram, so a
        weight of 0 keeps the colour columns but makes them inert; see docs/registration.md).
      viewpoint: f[3] sensor position the normals are turned towards (default: the origin,
        the camera centre of points in a camera frame).

    Returns:
      ``(normals f64[n, 3], features f64[n, 36])``: unit normals, then 33 FPFH bins and rgb.
    """
    o3d = open3d()
    array = check_cloud(points, "points")
    for value, label in (
        (normal_neighbours, "normal_neighbours"),
        (feature_neighbours, "feature_neighbours"),
    ):
        if not (isinstance(value, (int, np.integer)) and value >= 3):
            raise ValueError(f"{label} must be an integer >= 3; got {value!r}")
    if not (math.isfinite(color_weight) and color_weight >= 0):
        raise ValueError(f"color_weight must be a finite number >= 0; got {color_weight!r}")
    cloud = to_point_cloud(array)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(normal_neighbours)))
    cloud.orient_normals_towards_camera_location(_viewpoint(viewpoint, "viewpoint"))
    fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamKNN(int(feature_neighbours))
    )
    features = np.concatenate([np.asarray(fpfh.data).T, color_weight * array[:, 3:6]], axis=1)
    return np.asarray(cloud.normals), features


# ---------------------------------------------------------------------------------------------
# global registration


def match_features(source_features, target_features, *, mutual: bool = False) -> np.ndarray:
    """i64[k, 2] (source index, target index): nearest target feature of each source feature.

    With ``mutual``, only pairs that are each other's nearest neighbour; falls back to all
    forward pairs when fewer than 3 are mutual.
    """
    from scipy.spatial import cKDTree

    _, forward = cKDTree(target_features).query(source_features, k=1)
    pairs = np.stack([np.arange(len(source_features)), forward], axis=1).astype(np.int64)
    if mutual:
        _, backward = cKDTree(source_features).query(target_features, k=1)
        keep = backward[forward] == np.arange(len(source_features))
        if np.sum(keep) >= MIN_POINTS:
            pairs = pairs[keep]
    return pairs


def _kabsch(source, target):
    """Batched least-squares rigid fit: f64[b, k, 3] x2 -> (R f64[b, 3, 3], t f64[b, 3])."""
    source_mean = source.mean(axis=1, keepdims=True)
    target_mean = target.mean(axis=1, keepdims=True)
    covariance = np.einsum("bki,bkj->bij", source - source_mean, target - target_mean)
    u, _, vt = np.linalg.svd(covariance)
    sign = np.sign(np.linalg.det(np.einsum("bij,bjk->bik", u, vt)))
    sign = np.where(sign == 0, 1.0, sign)
    flip = np.ones(u.shape[:-1])
    flip[:, -1] = sign
    rotation = np.einsum("bji,bj,bkj->bik", vt, flip, u)
    translation = target_mean[:, 0] - np.einsum("bij,bj->bi", rotation, source_mean[:, 0])
    return rotation, translation


def ransac_correspondences(
    source_xyz,
    target_xyz,
    pairs,
    *,
    distance: float,
    seed: int = 0,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
    edge_similarity: float = 0.9,
) -> tuple[np.ndarray, int, int]:
    """Seeded RANSAC over feature correspondences, as Open3D's but bit-reproducible.

    Each iteration draws 3 correspondences, rejects the sample unless every edge of the source
    triangle and the matching target edge agree within ``edge_similarity`` (Open3D's
    ``CorrespondenceCheckerBasedOnEdgeLength``), fits a rigid transform (Kabsch), rejects it
    unless the 3 moved points lie within ``distance`` of their targets
    (``CorrespondenceCheckerBasedOnDistance``), and scores it by the number of correspondences
    within ``distance``. It stops after ``max_iterations`` or once
    ``log(1 - confidence) / log(1 - w**3)`` iterations have run, ``w`` being the best inlier
    ratio. The best hypothesis is then refitted on its inliers (3 rounds). Samples are drawn in
    vectorised batches from ``np.random.default_rng(seed)``, so the result does not depend on
    threads.

    Args:
      source_xyz: f64[n, 3]; target_xyz: f64[m, 3].
      pairs: i64[k, 2] correspondences (source index, target index), k >= 3.
      distance: the inlier distance.

    Returns:
      ``(transform f64[4, 4], inliers, iterations)``.
    """
    pairs = np.asarray(pairs, dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or len(pairs) < MIN_POINTS:
        raise ValueError(f"RANSAC needs at least 3 correspondences [k, 2]; got {pairs.shape}")
    matched_source = np.asarray(source_xyz, np.float64)[pairs[:, 0]]
    matched_target = np.asarray(target_xyz, np.float64)[pairs[:, 1]]
    count = len(pairs)
    rng = np.random.default_rng(seed)
    batch = int(min(4096, max(256, 4_000_000 // count)))
    squared = distance * distance
    best_inliers, best_error = 0, np.inf
    best = (np.eye(3), np.zeros(3))
    needed = max_iterations
    iterations = 0
    while iterations < min(needed, max_iterations):
        size = min(batch, max_iterations - iterations)
        iterations += size
        sample = rng.integers(0, count, size=(size, 3))
        p = matched_source[sample]
        q = matched_target[sample]
        edge_p = np.linalg.norm(p - p[:, [1, 2, 0]], axis=2)
        edge_q = np.linalg.norm(q - q[:, [1, 2, 0]], axis=2)
        ok = np.all(
            (np.minimum(edge_p, edge_q) >= edge_similarity * np.maximum(edge_p, edge_q))
            & (edge_p > 1e-9),
            axis=1,
        )
        if not np.any(ok):
            continue
        rotation, translation = _kabsch(p[ok], q[ok])
        moved = np.einsum("bij,bkj->bki", rotation, p[ok]) + translation[:, None]
        close = np.all(np.sum((moved - q[ok]) ** 2, axis=2) < squared, axis=1)
        if not np.any(close):
            continue
        rotation, translation = rotation[close], translation[close]
        moved_all = np.einsum("bij,kj->bki", rotation, matched_source) + translation[:, None]
        residual = np.sum((moved_all - matched_target[None]) ** 2, axis=2)
        inlier = residual < squared
        counts = inlier.sum(axis=1)
        errors = np.where(inlier, residual, 0.0).sum(axis=1) / np.maximum(counts, 1)
        # the best of the batch: most inliers, then the smallest error (deterministic argmin)
        order = np.lexsort((errors, -counts))
        top = order[0]
        if counts[top] > best_inliers or (counts[top] == best_inliers and errors[top] < best_error):
            best_inliers, best_error = int(counts[top]), float(errors[top])
            best = (rotation[top], translation[top])
            ratio = best_inliers / count
            if ratio >= 1.0:
                needed = 0
            elif ratio > 0.0:
                needed = math.log(1.0 - confidence) / math.log(1.0 - ratio**3)
    rotation, translation = best
    if best_inliers >= MIN_POINTS:
        for _ in range(3):  # refit on the inliers (least squares), keep it if it does not lose any
            moved = matched_source @ rotation.T + translation
            inlier = np.sum((moved - matched_target) ** 2, axis=1) < squared
            if np.sum(inlier) < max(best_inliers, MIN_POINTS):
                break
            best_inliers = int(np.sum(inlier))
            fitted = _kabsch(matched_source[inlier][None], matched_target[inlier][None])
            rotation, translation = fitted[0][0], fitted[1][0]
        moved = matched_source @ rotation.T + translation
        best_inliers = int(np.sum(np.sum((moved - matched_target) ** 2, axis=1) < squared))
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = translation
    return transform, best_inliers, iterations


# Open3D's random generator is one per process: seeding it and drawing from it must not
# interleave with another thread's seed and draws (build_map runs pairs in threads), or a
# seeded Open3D RANSAC / FGR would depend on the timing of the others.
_OPEN3D_RANDOM = threading.Lock()


def _open3d_ransac(
    source_cloud,
    target_cloud,
    source_features,
    target_features,
    *,
    distance,
    seed,
    max_iterations,
    confidence,
    mutual,
):
    o3d = open3d()
    reg = o3d.pipelines.registration
    # Open3D draws its samples from one shared generator across OpenMP threads, so only a
    # single thread makes the draw order (and the result) reproducible.
    with _OPEN3D_RANDOM, open3d_threads(1):
        o3d.utility.random.seed(int(seed))
        result = reg.registration_ransac_based_on_feature_matching(
            source_cloud,
            target_cloud,
            _feature(source_features),
            _feature(target_features),
            mutual,
            distance,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(distance),
            ],
            reg.RANSACConvergenceCriteria(max_iterations, confidence),
        )
    return np.asarray(result.transformation), len(result.correspondence_set)


def _feature(features):
    o3d = open3d()
    feature = o3d.pipelines.registration.Feature()
    feature.data = np.ascontiguousarray(np.asarray(features, np.float64).T)
    return feature


def _fgr(source_cloud, target_cloud, source_features, target_features, *, distance, seed):
    o3d = open3d()
    reg = o3d.pipelines.registration
    option = reg.FastGlobalRegistrationOption(maximum_correspondence_distance=distance)
    with _OPEN3D_RANDOM:
        o3d.utility.random.seed(int(seed))
        result = reg.registration_fgr_based_on_feature_matching(
            source_cloud, target_cloud, _feature(source_features), _feature(target_features), option
        )
    return np.asarray(result.transformation), len(result.correspondence_set)


# ---------------------------------------------------------------------------------------------
# refinement and verdict


def _check_refinement(refinement):
    if refinement not in REFINEMENTS:
        raise ValueError(f"refinement must be one of {REFINEMENTS}; got {refinement!r}")


def _refine_icp(
    source_cloud,
    target_cloud,
    init,
    distances,
    max_iterations,
    lambda_geometric,
    refinement="colored_icp",
):
    """The ``refinement`` ICP stages of two Open3D clouds (with normals), at each distance."""
    o3d = open3d()
    reg = o3d.pipelines.registration
    criteria = reg.ICPConvergenceCriteria(
        relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=int(max_iterations)
    )
    transform = np.asarray(init, np.float64)
    for distance, stage in [(d, stage) for d in distances for stage in _STAGES[refinement]]:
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
    refinement: str = "colored_icp",
) -> RegistrationResult:
    """Colored ICP (Park et al. 2017, Open3D) of two coloured clouds or maps from ``init``.

    For refining a pose on merged multi-camera maps, or on the voxel clouds behind two maps.

    Args:
      source: f32[n, 6] xyz + rgb; target: f32[m, 6].
      init: f64[4, 4] initial source -> target transform.
      distance: correspondence distance (same units as the points); also the distance at which
        the returned fitness / RMSE are measured.
      max_iterations: Colored ICP iterations per scale.
      scales: multiples of ``distance`` run coarse to fine (e.g. ``(2.0, 1.0)``).
      normal_neighbours: nodes per normal (normals are estimated here).
      source_viewpoint, target_viewpoint: f[3] sensor positions the normals face.
      lambda_geometric: Colored ICP's weight of the geometric term (1 - weight of colour).
      threads: Open3D threads while it runs (1: bit-identical results; None: Open3D's default).
      refinement: ``"colored_icp"`` (default here), ``"gicp_colored_icp"`` (Generalized ICP,
        then Colored ICP from its pose; ``register``'s default), ``"gicp"`` (Generalized ICP, no
        colour) or ``"point_to_plane"``; docs/registration.md gives what each measured.

    Returns:
      A ``RegistrationResult`` (``method="icp"``); ``spacing`` is the larger median nearest-point
      distance of the two inputs, and ``success`` is ``judge`` at ``eval_distance=distance``.
    """
    o3d = open3d()
    source, target = _check_pair(source, target)
    init = _check_transform(init)
    _check_refinement(refinement)
    if not (isinstance(distance, (int, float)) and math.isfinite(distance) and distance > 0):
        raise ValueError(f"distance must be a positive number; got {distance!r}")
    with open3d_threads(threads):
        start = time.perf_counter()
        clouds = []
        for points, viewpoint, name in (
            (source, source_viewpoint, "source_viewpoint"),
            (target, target_viewpoint, "target_viewpoint"),
        ):
            cloud = to_point_cloud(points)
            cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(normal_neighbours)))
            cloud.orient_normals_towards_camera_location(_viewpoint(viewpoint, name))
            clouds.append(cloud)
        transform = _refine_icp(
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
        )


# ---------------------------------------------------------------------------------------------
# the pipeline


def register(
    source_nodes,
    target_nodes,
    *,
    seed: int = 0,
    method: str = "ransac",
    color_weight: float = 0.0,
    normal_neighbours: int = 30,
    feature_neighbours: int = 50,
    mutual: bool = False,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
    ransac_distance: float = RANSAC_DISTANCE,
    icp_scales=ICP_SCALES,
    icp_iterations: int = 100,
    lambda_geometric: float = LAMBDA_GEOMETRIC,
    refine: bool = True,
    refinement: str = REFINEMENT,
    refine_on=None,
    source_viewpoint=None,
    target_viewpoint=None,
    spacing: float | None = None,
    threads: int | None = 1,
) -> RegistrationResult:
    """Estimate the rigid transform that maps the source map onto the target map.

    Args:
      source_nodes: f32[n, 6] xyz + rgb nodes (``jaxgng.export_graph``) or any coloured points.
      target_nodes: f32[m, 6].
      seed: integer seed of the global stage; the same seed gives the same transform.
      method: ``"ransac"`` (default; seeded, thread-independent), ``"open3d_ransac"`` (Open3D's
        RANSAC, made reproducible by one thread + ``o3d.utility.random.seed``) or ``"fgr"``.
      color_weight: factor on the rgb appended to the FPFH features.
      normal_neighbours, feature_neighbours: 30 and 50 nearest nodes (the paper).
      mutual: keep only mutually nearest feature matches.
      max_iterations, confidence: RANSAC stopping rule (100,000 and 0.999).
      ransac_distance: RANSAC / FGR inlier distance, in spacings.
      icp_scales: ICP correspondence distances in spacings, coarse to fine.
      icp_iterations: ICP iterations per stage and scale (100, the paper).
      refine: run the refinement (False returns the global estimate, judged the same way).
      refinement: the local stage. ``"gicp_colored_icp"`` (default): Generalized ICP on the
        node geometry, which lands on the same pose from any start within a few cm, then the
        paper's Colored ICP from there. ``"colored_icp"`` (the paper's alone), ``"gicp"`` or
        ``"point_to_plane"``. Every stage runs at each of ``icp_scales``.
      refine_on: optional ``(source_cloud f32[N, 6], target_cloud f32[M, 6])`` in the same frames
        as the maps (e.g. the voxel clouds the maps were fitted to): the refinement then runs on
        them, with distances scaled by *their* spacing; the verdict stays on the nodes.
      source_viewpoint, target_viewpoint: f[3] sensor positions the normals face (default the
        origin: the camera centre of a map in its camera's frame).
      spacing: override the measured node spacing (same units as the points).
      lambda_geometric: Colored ICP's weight of the geometric term (1 - weight of colour).
      threads: Open3D threads while it runs; 1 (default) makes the result bit-identical for a
        seed, None leaves Open3D's setting (faster on many cores, last-bit differences).

    Returns:
      A ``RegistrationResult``. ``success`` is False when fitness < ``MIN_FITNESS`` or the RMSE
      exceeds ``MAX_RMSE`` spacings at one spacing: a pair that does not overlap is reported as
      such, not as a confident wrong pose.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    _check_refinement(refinement)
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise TypeError(f"seed must be an integer; got {seed!r}")
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 1):
        raise ValueError(f"max_iterations must be a positive integer; got {max_iterations!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1); got {confidence!r}")
    source, target = _check_pair(source_nodes, target_nodes)
    source_viewpoint = _viewpoint(source_viewpoint, "source_viewpoint")
    target_viewpoint = _viewpoint(target_viewpoint, "target_viewpoint")
    with open3d_threads(threads):
        times = {}
        start = time.perf_counter()
        if spacing is None:
            spacing = max(node_spacing(source), node_spacing(target))
        elif not (math.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be a positive number; got {spacing!r}")
        features = {}
        clouds = {}
        for key, points, viewpoint in (
            ("source", source, source_viewpoint),
            ("target", target, target_viewpoint),
        ):
            normals, features[key] = estimate_normals_and_features(
                points,
                normal_neighbours=normal_neighbours,
                feature_neighbours=feature_neighbours,
                color_weight=color_weight,
                viewpoint=viewpoint,
            )
            clouds[key] = to_point_cloud(points, normals)
        after_features = time.perf_counter()
        times["features"] = after_features - start

        distance = ransac_distance * spacing
        iterations = 0
        pairs = match_features(features["source"], features["target"], mutual=mutual)
        if method == "ransac":
            global_transform, inliers, iterations = ransac_correspondences(
                source[:, :3],
                target[:, :3],
                pairs,
                distance=distance,
                seed=int(seed),
                max_iterations=int(max_iterations),
                confidence=confidence,
            )
        elif method == "open3d_ransac":
            global_transform, inliers = _open3d_ransac(
                clouds["source"],
                clouds["target"],
                features["source"],
                features["target"],
                distance=distance,
                seed=int(seed),
                max_iterations=int(max_iterations),
                confidence=confidence,
                mutual=mutual,
            )
        else:
            global_transform, inliers = _fgr(
                clouds["source"],
                clouds["target"],
                features["source"],
                features["target"],
                distance=distance,
                seed=int(seed),
            )
        after_global = time.perf_counter()
        times["global"] = after_global - after_features

        transform = global_transform
        if refine and np.all(np.isfinite(global_transform)):
            if refine_on is None:
                icp_source, icp_target, icp_spacing = clouds["source"], clouds["target"], spacing
            else:
                if not (isinstance(refine_on, (tuple, list)) and len(refine_on) == 2):
                    raise ValueError("refine_on must be a pair (source_cloud, target_cloud)")
                dense_source, dense_target = _check_pair(*refine_on)
                icp_spacing = max(node_spacing(dense_source), node_spacing(dense_target))
                icp_source = _cloud_with_normals(dense_source, normal_neighbours, source_viewpoint)
                icp_target = _cloud_with_normals(dense_target, normal_neighbours, target_viewpoint)
            transform = _refine_icp(
                icp_source,
                icp_target,
                global_transform,
                [s * icp_spacing for s in icp_scales],
                icp_iterations,
                lambda_geometric,
                refinement,
            )
        after_refine = time.perf_counter()
        times["refine"] = after_refine - after_global

        eval_distance = EVAL_DISTANCE * spacing
        fitness, rmse, matched = evaluate(source, target, transform, eval_distance)
        support = count_support(source, target, pairs, transform, distance)
        end = time.perf_counter()
        times["verify"] = end - after_refine
        times["total"] = end - start
        return RegistrationResult(
            transform=np.asarray(transform, np.float64),
            fitness=fitness,
            inlier_rmse=rmse,
            correspondences=matched,
            success=judge(fitness, rmse, spacing, support, transform),
            seconds=times,
            spacing=spacing,
            eval_distance=eval_distance,
            method=method,
            global_transform=np.asarray(global_transform, np.float64),
            global_inliers=int(inliers),
            support=support,
            iterations=int(iterations),
        )


def _cloud_with_normals(points, neighbours, viewpoint):
    o3d = open3d()
    cloud = to_point_cloud(points)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(neighbours)))
    cloud.orient_normals_towards_camera_location(viewpoint)
    return cloud


def register_voxel(
    source_cloud,
    target_cloud,
    *,
    voxel_size: float = 0.01,
    seed: int = 0,
    method: str = "ransac",
    **options,
) -> RegistrationResult:
    """The voxel-only baseline of Table 6: voxel cloud -> FPFH -> global stage -> Colored ICP.

    The clouds are downsampled with Open3D's ``voxel_down_sample`` and passed to ``register``
    (same features, RANSAC / FGR, refinement, thresholds scaled by the voxel cloud's spacing,
    verdict), so the only difference to the map pipeline is the point set.

    Args:
      source_cloud: f32[N, 6] xyz + rgb; target_cloud: f32[M, 6].
      voxel_size: voxel edge (0.01 m in the paper).
      seed, method, **options: as for ``register``.

    Returns:
      ``register``'s result, with ``seconds["downsample"]`` added to the stages and total.
    """
    start = time.perf_counter()
    source = voxel_downsample(source_cloud, voxel_size)
    target = voxel_downsample(target_cloud, voxel_size)
    seconds = time.perf_counter() - start
    result = register(source, target, seed=seed, method=method, **options)
    stages = {"downsample": seconds, **result.seconds}
    stages["total"] = result.seconds["total"] + seconds
    return dataclasses.replace(result, seconds=stages)
