"""Pairwise registration of two maps or clouds (section 4.1): ``register`` and its variants.

Pipeline (``register``), for a source and a target set of xyz + rgb nodes, or xyz-only points:

1. ``spacing``: the maps' own node spacing, the median distance from a node to its nearest other
   node, taken as the larger of the two maps' values. Every distance threshold is a multiple of
   it (the paper's fixed 0.01 m fits 1 cm voxels, not 2000-node maps whose nodes lie several
   cm apart). See docs/registration.md for the rule and the measurements behind the factors.
2. Normals and FPFH (+ colour) features (``jaxgng.registration.features``).
3. Global registration on feature correspondences (``jaxgng.registration.global_stage``): our seeded
   RANSAC (default), Open3D's RANSAC or FGR.
4. Refinement (``jaxgng.registration.local_stage``): Generalized ICP then Colored ICP by default;
Generalized
   ICP alone on xyz-only points.
5. The label-free verdict (``jaxgng.registration.local_stage.judge``).

The options live in ``RegistrationConfig`` (``jaxgng.registration.config``), with named presets
for the paper's pipeline and the baselines of Tables 6-7. Open3D runs on one thread during a call
by default (``threads=1``): its parallel reductions otherwise change the last bits run to run.

"""

from __future__ import annotations

import math
import time

import numpy as np

from jaxgng._util.open3d import open3d_threads
from jaxgng.registration.config import RegistrationConfig, resolve_config
from jaxgng.registration.features import (
    cloud_with_normals,
    estimate_normals_and_features,
    match_features,
)
from jaxgng.registration.global_stage import (
    GLOBAL_METHODS,
    DistinctPoses,
    ransac_hypotheses,
)
from jaxgng.registration.inputs import (
    check_pair,
    check_viewpoint,
    has_color,
    node_spacing,
    to_point_cloud,
    voxel_downsample,
)
from jaxgng.registration.local_stage import (
    EVAL_DISTANCE,
    RegistrationResult,
    count_support,
    evaluate,
    judge,
    refine_icp,
    resolve_refinement,
)


def register(
    source_nodes,
    target_nodes,
    *,
    seed: int = 0,
    config: RegistrationConfig | str | None = None,
    source_viewpoint=None,
    target_viewpoint=None,
    refine_on=None,
    **options,
) -> RegistrationResult:
    """Estimate the rigid transform that maps the source map onto the target map.

    Args:
      source_nodes: f32[n, 6] xyz + rgb nodes (``jaxgng.export_graph``) or any coloured points,
        or f32[n, 3] xyz-only points (registered on geometry: FPFH, RANSAC, Generalized ICP).
      target_nodes: f32[m, 6] (or f32[m, 3]; the same width as the source).
      seed: integer seed of the global stage; the same seed gives the same transform.
      config: a ``RegistrationConfig``, a preset name (``"default"``, ``"paper"``, ``"fgr"``,
        ``"voxel"``) or None (the default config).
      source_viewpoint, target_viewpoint: f[3] sensor positions the normals face (default the
        origin: the camera centre of a map in its camera's frame).
      refine_on: optional ``(source_cloud f32[N, F], target_cloud f32[M, F])`` in the same frames
        as the maps (e.g. the voxel clouds the maps were fitted to): the refinement then runs on
        them, with distances scaled by *their* spacing; the verdict stays on the nodes.
      **options: fields of ``RegistrationConfig`` replacing those of ``config`` (the keyword
        arguments of earlier versions, e.g. ``method="fgr"``, ``refinement="gicp"``).

    Returns:
      A ``RegistrationResult``. ``success`` is False when fitness < ``MIN_FITNESS`` or the RMSE
      exceeds ``MAX_RMSE`` spacings at one spacing: a pair that does not overlap is reported as
      such, not as a confident wrong pose.

    Raises:
      ValueError / TypeError naming the fix, before any work: bad points, options, or a
      refinement the points cannot take (Colored ICP on xyz-only points).
    """
    cfg = resolve_config(config, options)
    pair = _Pair.prepare(
        source_nodes, target_nodes, seed, cfg, source_viewpoint, target_viewpoint, refine_on
    )
    with open3d_threads(cfg.threads):
        pair.compute_features()
        tick = time.perf_counter()
        distance = cfg.ransac_distance * pair.spacing
        method = GLOBAL_METHODS[cfg.method]
        global_transform, inliers, iterations = method.run(pair, distance, int(seed), cfg)
        pair.times["global"] = time.perf_counter() - tick
        refiner = pair.refiner()
        return pair.finish(global_transform, inliers, iterations, refiner)


def register_hypotheses(
    source_nodes,
    target_nodes,
    k: int = 5,
    *,
    seed: int = 0,
    config: RegistrationConfig | str | None = None,
    source_viewpoint=None,
    target_viewpoint=None,
    refine_on=None,
    **options,
) -> list[RegistrationResult]:
    """Up to ``k`` distinct registrations of one pair: the best RANSAC hypotheses, each refined.

    For choosing among them with more than the pair's own evidence (e.g. consistency around
    camera cycles, where a 90- or 180-degree flip that wins one pair loses the cycle).

    Args:
      source_nodes, target_nodes, seed, config, source_viewpoint, target_viewpoint, refine_on,
        **options: as for ``register``; the config's method must be ``"ransac"``.
      k: the most hypotheses returned (>= 1).

    Returns:
      1 to ``k`` ``RegistrationResult``s in RANSAC rank order (``global_inliers`` descending,
      ties by the smaller inlier error; ``hypothesis`` is the rank), their ``seconds`` the
      shared ``features`` / ``global`` stages and their own ``refine`` / ``verify``. The first
      equals ``register(source_nodes, target_nodes, seed=seed, config=config)`` bit for bit. Any
      two differ by more than ``config.distinct_angle_deg`` in rotation or by more than
      ``config.distinct_shift`` spacings in where they put the source centroid, both as RANSAC
      found them and after refinement (a hypothesis whose refinement joins a better one's pose
      is dropped), so fewer than ``k`` come back when the pair has fewer distinct modes.
    """
    cfg = resolve_config(config, options, "register_hypotheses")
    if not GLOBAL_METHODS[cfg.method].hypotheses:
        keeping = " or ".join(f'method="{n}"' for n, m in GLOBAL_METHODS.items() if m.hypotheses)
        raise ValueError(
            f"register_hypotheses needs {keeping} (it keeps several hypotheses); "
            f"{cfg.method!r} gives one pose, use register"
        )
    if not (isinstance(k, (int, np.integer)) and not isinstance(k, bool) and k >= 1):
        raise ValueError(f"k must be a positive integer; got {k!r}")
    pair = _Pair.prepare(
        source_nodes, target_nodes, seed, cfg, source_viewpoint, target_viewpoint, refine_on
    )
    with open3d_threads(cfg.threads):
        pair.compute_features()
        tick = time.perf_counter()
        shift = cfg.distinct_shift * pair.spacing
        transforms, inliers, iterations = ransac_hypotheses(
            pair.source[:, :3],
            pair.target[:, :3],
            pair.pairs,
            distance=cfg.ransac_distance * pair.spacing,
            k=int(k),
            min_angle_deg=cfg.distinct_angle_deg,
            min_shift=shift,
            seed=int(seed),
            max_iterations=cfg.max_iterations,
            confidence=cfg.confidence,
        )
        pair.times["global"] = time.perf_counter() - tick
        refiner = pair.refiner()
        same = DistinctPoses(pair.source[:, :3].mean(axis=0), cfg.distinct_angle_deg, shift)
        results = []
        for rank, (transform, count) in enumerate(zip(transforms, inliers)):
            result = pair.finish(transform, count, iterations, refiner, hypothesis=rank)
            pose = result.transform
            if not any(
                same.close(pose[:3, :3], pose[:3, 3], r.transform[:3, :3], r.transform[:3, 3])
                for r in results
            ):
                results.append(result)
        return results


class _Pair:
    """One source / target pair through the stages of ``register``: checks, features, verdict."""

    @classmethod
    def prepare(cls, source, target, seed, cfg, source_viewpoint, target_viewpoint, refine_on):
        """Every check, before any work."""
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
            raise TypeError(f"seed must be an integer; got {seed!r}")
        pair = cls()
        pair.cfg = cfg
        pair.times = {}
        pair.source, pair.target = check_pair(source, target)
        pair.refinement = resolve_refinement(cfg.refinement, has_color(pair.source))
        pair.viewpoints = (
            check_viewpoint(source_viewpoint, "source_viewpoint"),
            check_viewpoint(target_viewpoint, "target_viewpoint"),
        )
        pair.refine_on = None
        if refine_on is not None:
            if not (isinstance(refine_on, (tuple, list)) and len(refine_on) == 2):
                raise ValueError("refine_on must be a pair (source_cloud, target_cloud)")
            pair.refine_on = check_pair(*refine_on)
            if has_color(pair.refine_on[0]) != has_color(pair.source):
                raise ValueError(
                    "refine_on clouds must have colour exactly when the maps do (both [n, 6] or "
                    f"both [n, 3]); got maps [n, {pair.source.shape[1]}], clouds "
                    f"[N, {pair.refine_on[0].shape[1]}]"
                )
        return pair

    def compute_features(self):
        """The optional voxel averaging, spacing, normals, FPFH (+ colour), correspondences."""
        cfg = self.cfg
        if cfg.voxel_size > 0:
            tick = time.perf_counter()
            source = voxel_downsample(self.source, cfg.voxel_size)
            target = voxel_downsample(self.target, cfg.voxel_size)
            self.source, self.target = check_pair(source, target)
            self.times["downsample"] = time.perf_counter() - tick
        tick = time.perf_counter()
        if cfg.spacing is None:
            self.spacing = max(node_spacing(self.source), node_spacing(self.target))
        else:
            self.spacing = float(cfg.spacing)
        self.features, self.clouds = [], []
        for points, viewpoint in zip((self.source, self.target), self.viewpoints):
            normals, features = estimate_normals_and_features(
                points,
                normal_neighbours=cfg.normal_neighbours,
                feature_neighbours=cfg.feature_neighbours,
                color_weight=cfg.color_weight,
                viewpoint=viewpoint,
            )
            self.features.append(features)
            self.clouds.append(to_point_cloud(points, normals))
        self.pairs = match_features(*self.features, mutual=cfg.mutual)
        self.times["features"] = time.perf_counter() - tick

    def refiner(self):
        """``(source_cloud, target_cloud, spacing)`` to refine on; None without refinement."""
        if not self.cfg.refine:
            return None
        if self.refine_on is None:
            return (*self.clouds, self.spacing)
        dense_source, dense_target = self.refine_on
        spacing = max(node_spacing(dense_source), node_spacing(dense_target))
        normals = self.cfg.normal_neighbours
        return (
            cloud_with_normals(dense_source, normals, self.viewpoints[0]),
            cloud_with_normals(dense_target, normals, self.viewpoints[1]),
            spacing,
        )

    def finish(self, global_transform, inliers, iterations, refiner, hypothesis=0):
        """Refine ``global_transform`` and judge it: the ``RegistrationResult``."""
        cfg = self.cfg
        tick = time.perf_counter()
        times = dict(self.times)
        transform, refinement = global_transform, "none"
        if refiner is not None and np.all(np.isfinite(global_transform)):
            source_cloud, target_cloud, spacing = refiner
            transform = refine_icp(
                source_cloud,
                target_cloud,
                global_transform,
                [s * spacing for s in cfg.icp_scales],
                cfg.icp_iterations,
                cfg.lambda_geometric,
                self.refinement,
            )
            refinement = self.refinement
        after_refine = time.perf_counter()
        times["refine"] = after_refine - tick
        eval_distance = EVAL_DISTANCE * self.spacing
        fitness, rmse, matched = evaluate(self.source, self.target, transform, eval_distance)
        distance = cfg.ransac_distance * self.spacing
        support = count_support(self.source, self.target, self.pairs, transform, distance)
        end = time.perf_counter()
        times["verify"] = end - after_refine
        times["total"] = sum(v for key, v in times.items() if key != "total")
        return RegistrationResult(
            transform=np.asarray(transform, np.float64),
            fitness=fitness,
            inlier_rmse=rmse,
            correspondences=matched,
            success=judge(fitness, rmse, self.spacing, support, transform),
            seconds=times,
            spacing=self.spacing,
            eval_distance=eval_distance,
            method=cfg.method,
            global_transform=np.asarray(global_transform, np.float64),
            global_inliers=int(inliers),
            support=support,
            iterations=int(iterations),
            refinement=refinement,
            hypothesis=int(hypothesis),
        )


def register_voxel(
    source_cloud,
    target_cloud,
    *,
    voxel_size: float = 0.01,
    seed: int = 0,
    config: RegistrationConfig | str | None = None,
    **options,
) -> RegistrationResult:
    """The voxel-only baseline of Table 6: voxel cloud -> FPFH -> global stage -> refinement.

    ``register`` with ``voxel_size`` set (the ``"voxel"`` preset at 0.01 m): the clouds are
    voxel-averaged and registered like maps (same features, RANSAC / FGR, refinement,
    thresholds scaled by the voxel cloud's spacing, verdict), so the only difference to the map
    pipeline is the point set.

    Args:
      source_cloud: f32[N, 3 | 6]; target_cloud: f32[M, 3 | 6].
      voxel_size: voxel edge (0.01 m in the paper), > 0.
      seed, config, **options: as for ``register`` (e.g. ``method="fgr"``).

    Returns:
      ``register``'s result; ``seconds["downsample"]`` is part of the stages and the total.
    """
    if not (isinstance(voxel_size, (int, float)) and math.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive number of metres; got {voxel_size!r}")
    options["voxel_size"] = float(voxel_size)
    return register(source_cloud, target_cloud, seed=seed, config=config, **options)
