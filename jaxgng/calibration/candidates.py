"""Verified pose candidates for every pair of cameras (the first stage of ``refine="verified"``).

Per pair of cameras the feature RANSAC on the maps gives its best distinct poses (both
directions), and a plane sweep (``registration.global_stage.plane_sweep``) the best turns about the
plane the best RANSAC pose matched, and about each camera's own main plane: in a room whose
middle is symmetric the true pose is often among the sweep's and rarely among the feature
RANSAC's (ICL-NUIM, one 5-camera set: 10 of 20 ordered pairs had it within 10 deg / 30 cm among
the best 40 feature-RANSAC poses; 2026-12-20, commit b9a7846). Measured (2026-12-20, commit b9a7846,
the 2-core CPU VM) on 7 sets (62 pairs, noisy ICL-NUIM depth and 7-Scenes): a candidate within
5 deg / 15 cm of the truth for 36 pairs without the sweep, 48 with it; a plane-kept 2-point
RANSAC on the features added none. Every pose is checked densely (``jaxgng.calibration.visibility``:
overlap, and points that land in the other camera's free space); the best few that nothing
contradicts are refined by point-to-plane ICP on the dense clouds and checked again. What comes out
is a short list of *candidates* per pair, each with its overlap, colour agreement and contradiction;
the placement (``jaxgng.calibration.placement``) chooses among them with every camera at once.

A ``register_fn`` given to ``build_map`` replaces the RANSAC stages and the ICP: its transforms
(both directions) that pass its own verdict (``success``), and the hypotheses of its
``hypotheses`` method if it has one, are the poses checked, as they are.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time

import numpy as np

from jaxgng._util.geometry import transform_xyz
from jaxgng._util.open3d import open3d_threads
from jaxgng.calibration.pairs import pair_seed
from jaxgng.calibration.visibility import VisibilityConfig, align, pair_agreement
from jaxgng.registration.features import estimate_normals_and_features, match_features
from jaxgng.registration.global_stage import (
    RANSAC_DISTANCE,
    dominant_normal,
    ground_height,
    plane_sweep,
    ransac_hypotheses,
    rotation_between,
)
from jaxgng.registration.inputs import node_spacing

# The candidates' ICP distances, in fine-voxel sizes, coarse to fine: the first reaches a pose
# that RANSAC left 10-20 cm slid along a mostly flat overlap (a floor, a table top; 2026-12-20,
# commit ba81167, the 2-core CPU VM).
ICP_SCALES = (6.0, 3.0, 1.5, 1.0)


@dataclasses.dataclass(frozen=True)
class VerificationConfig:
    """Options of the verified strategy (``MapOptions.verification``).

    Attributes:
      ransac_modes: distinct feature-RANSAC poses kept per direction of a pair.
      ransac_iterations: the most feature-RANSAC draws per direction of a pair. Between maps
        of two views 2-5 % of the feature matches are inliers, so the 0.999-confidence stop is
        never reached (2026-12-20, commit 883a7f3, the 2-core CPU VM, as below) and
        every run draws this many. 30,000 instead of RANSAC's usual 100,000 placed the same cameras
        on 15 ICL-NUIM and 8 7-Scenes trials of ``experiments/studies/exact_truth.py`` (errors
        within 0.06 deg / 0.07 cm of the 100,000 draws' on ICL-NUIM, 0.13 deg / 0.55 cm on 7-Scenes,
        whose truth is good to 8 cm) in under a third of the RANSAC time; the plane sweep finds the
        poses a symmetric middle hides from the features.
      sweep_modes: the best turns of the plane sweep (``registration.global_stage.plane_sweep``)
      kept
        per pair (0 turns it off).
      refined: candidates per pair refined by ICP and kept (the best the loose check ranks).
      loose_contradiction: a pose contradicting more than this fraction of the seen points in
        the loose check (before ICP) is dropped.
      loose_clear: poses contradicting at most this fraction in the loose check are refined
        first (then the others, each group by overlap): a symmetric flip overlaps more than
        the truth, but it contradicts.
      max_contradiction: a candidate, and a camera's placement against all placed cameras, may
        contradict at most this fraction of the points the other cameras see. The exact
        ICL-NUIM poses contradict 0-1.8 %, symmetric flips typically 5-40 % (the score and the
        ambiguity test handle those nearer); on real Kinect depth the dense optimum itself
        reaches 3.5 % (7-Scenes public set, a camera against its neighbour, started at the
        ground truth), so 5 %: at 3 % that camera was left unplaced in 2 of 5 trials.
      min_overlap: a placement needs at least this overlap (both directions' matched points over
        the compared ones) with the placed cameras.
      ambiguity: a camera whose second-best distinct placement scores at least this fraction of
        its best is ambiguous: not placed, and its report says so.
      distance: the match distance of the final checks, in fine-voxel sizes.
      visibility: the ``VisibilityConfig`` of the dense checks.
    """

    ransac_modes: int = 8
    ransac_iterations: int = 30_000
    sweep_modes: int = 6
    refined: int = 3
    loose_contradiction: float = 0.1
    loose_clear: float = 0.03
    max_contradiction: float = 0.05
    min_overlap: float = 0.05
    ambiguity: float = 0.8
    distance: float = 1.5
    visibility: VisibilityConfig = VisibilityConfig()  # noqa: RUF009 (frozen, hashable)

    def __post_init__(self):
        for name in ("ransac_modes", "ransac_iterations", "refined"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"VerificationConfig.{name} must be an int >= 1; got {value!r}")
        value = self.sweep_modes
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise ValueError(f"VerificationConfig.sweep_modes must be an int >= 0; got {value!r}")
        for name in (
            "loose_contradiction",
            "loose_clear",
            "max_contradiction",
            "min_overlap",
            "ambiguity",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"VerificationConfig.{name} must lie in [0, 1]; got {value!r}")
        if not (isinstance(self.distance, (int, float)) and self.distance > 0):
            raise ValueError(f"VerificationConfig.distance must be positive; got {self.distance!r}")
        if not isinstance(self.visibility, VisibilityConfig):
            raise TypeError(f"visibility must be a VisibilityConfig; got {self.visibility!r}")


@dataclasses.dataclass(frozen=True)
class PairCandidate:
    """One checked pose between two cameras.

    Attributes:
      source, target: camera indices, source < target.
      transform: f64[4, 4] source -> target (refined).
      overlap, colour, contradiction: of the dense check in both directions
        (``jaxgng.calibration.visibility.Agreement``).
      origin: ``"ransac"``, ``"sweep"`` or ``"register_fn"``.
    """

    source: int
    target: int
    transform: np.ndarray
    overlap: float
    colour: float
    contradiction: float
    origin: str


class _Camera:
    """One camera's map, its features (FPFH of the xyz nodes) and its view's Open3D cloud,
    computed once for all its pairs."""

    def __init__(self, nodes, view, viewpoint, features: bool):
        self.nodes = np.asarray(nodes, np.float32)
        self.xyz = self.nodes[:, :3].astype(np.float64)
        self.spacing = node_spacing(self.xyz)
        if features:
            self.node_normals, self.features = estimate_normals_and_features(
                self.xyz, viewpoint=viewpoint
            )
            # the camera's own main plane (its floor, in a room) for the plane sweep
            self.normal, _ = dominant_normal(self.node_normals)
            if self.normal @ (np.asarray(viewpoint) - self.xyz.mean(axis=0)) < 0:
                self.normal = -self.normal  # facing the camera, as the node normals do
            self.ground = ground_height(self.xyz, self.normal)
        self.view = view


def pair_candidates(
    maps, views, viewpoints, fine_voxel, seed, config, *, register_fn=None, workers=1, progress=None
):
    """The checked candidates of every pair of cameras.

    Args:
      maps: per camera f32[m_c, F] map nodes in its own frame.
      views: per camera a ``jaxgng.calibration.visibility.CameraView`` of its fine cloud.
      viewpoints: per camera f64[3] camera centre.
      fine_voxel: the voxel size (metres) of the views' clouds.
      seed: the run's integer seed (each pair's: ``pair_seed(seed, [s], [t])``).
      config: a ``VerificationConfig``.
      register_fn: optional ``f(source, target, seed)`` replacing the RANSAC stages.
      workers: pairs checked at once (threads); the result does not depend on it.
      progress: optional callback of dicts (``stage``, ``done``, ``total``).

    Returns:
      ``(candidates, rows, seconds)``: per unordered pair ``(s, t)`` the list of
      ``PairCandidate`` best first, one table row per pair (``MultiViewResult.pairs``), and
      the stage's wall time.
    """
    tick = time.perf_counter()
    n_cams = len(maps)
    with open3d_threads(1):
        cameras = [
            _Camera(maps[c], views[c], viewpoints[c], register_fn is None) for c in range(n_cams)
        ]
        jobs = [(s, t) for s in range(n_cams) for t in range(s + 1, n_cams)]

        def one(job):
            s, t = job
            started = time.perf_counter()
            out = _candidates_of(
                cameras[s], cameras[t], s, t, fine_voxel, seed, config, register_fn
            )
            return out, time.perf_counter() - started

        results = []
        if workers <= 1 or len(jobs) < 2:
            for done, job in enumerate(jobs, start=1):
                results.append(one(job))
                _report(progress, done, len(jobs))
        else:
            with concurrent.futures.ThreadPoolExecutor(min(workers, len(jobs))) as pool:
                futures = [pool.submit(one, job) for job in jobs]
                for done, _ in enumerate(concurrent.futures.as_completed(futures), start=1):
                    _report(progress, done, len(jobs))
                results = [future.result() for future in futures]
    candidates, rows = {}, []
    for (s, t), (found, seconds) in zip(jobs, results):
        candidates[(s, t)] = found
        best = found[0] if found else None
        rows.append(
            {
                "round": 1,
                "source": [s],
                "target": [t],
                "seed": pair_seed(seed, [s], [t]),
                "transform": (np.eye(4) if best is None else best.transform).tolist(),
                "fitness": 0.0 if best is None else best.overlap,
                "overlap": 0.0 if best is None else best.overlap,
                "colour": None if best is None else best.colour,
                "contradiction": None if best is None else best.contradiction,
                "accepted": best is not None and _acceptable(best, config),
                "candidates": len(found),
                "alternatives": [
                    {
                        "transform": c.transform.tolist(),
                        "fitness": c.overlap,
                        "success": _acceptable(c, config),
                        "contradiction": c.contradiction,
                        "origin": c.origin,
                    }
                    for c in found[1:]
                ],
                "origin": None if best is None else best.origin,
                "seconds": seconds,
            }
        )
    return candidates, rows, time.perf_counter() - tick


def _acceptable(candidate, config) -> bool:
    return (
        candidate.contradiction <= config.max_contradiction
        and candidate.overlap >= config.min_overlap
    )


def _report(progress, done, total):
    if progress is not None:
        progress({"stage": "verify", "done": done, "total": total})


def _candidates_of(a, b, s, t, fine_voxel, seed, config, register_fn):
    """The checked candidates of one pair: poses, loose check, ICP of the best, final check."""
    poses = _poses_to_check(a, b, s, t, seed, config, register_fn)
    loose = max(2.0 * fine_voxel, 1.5 * max(a.spacing, b.spacing))
    checked = []
    for pose, origin in poses:
        agreement = pair_agreement(a.view, b.view, pose, loose, stride=3)
        if agreement.contradiction <= config.loose_contradiction and agreement.matched:
            # what nothing contradicts first, then by overlap (stable: RANSAC order on ties)
            clear = agreement.contradiction <= config.loose_clear
            checked.append((not clear, -agreement.overlap, pose, origin))
    checked.sort(key=lambda item: item[:2])
    distance = config.distance * fine_voxel
    out: list[PairCandidate] = []
    for _, _, pose, origin in checked[: 2 * config.refined]:  # ICPs that join another: 2x
        if len(out) == config.refined:
            break
        if origin == "register_fn":
            refined = pose  # a registration function refines its own poses
        else:
            refined = align(a.view, b.view, pose, [s * fine_voxel for s in ICP_SCALES])
        if any(_same_pose(refined, other.transform) for other in out):
            continue
        agreement = pair_agreement(a.view, b.view, refined, distance)
        if agreement.overlap < 0.2 * config.min_overlap:
            continue  # the ICP slid it off the overlap: nothing to keep
        out.append(
            PairCandidate(
                source=s,
                target=t,
                transform=refined,
                overlap=agreement.overlap,
                colour=agreement.colour,
                contradiction=agreement.contradiction,
                origin=origin,
            )
        )
    out.sort(key=lambda c: (not _acceptable(c, config), -c.overlap))
    return out


def _poses_to_check(a, b, s, t, seed, config, register_fn):
    """``(f64[4, 4] s -> t, origin)`` poses: RANSAC both ways and the plane-kept search, or the
    ``register_fn``'s."""
    from scipy.spatial import cKDTree

    if register_fn is not None:
        return _register_fn_poses(a, b, s, t, seed, register_fn, config)
    spacing = max(a.spacing, b.spacing)
    distance = RANSAC_DISTANCE * spacing
    poses = []
    forward = None
    for source, target, flip in ((a, b, False), (b, a, True)):
        pairs = match_features(source.features, target.features)
        transforms, _, _ = ransac_hypotheses(
            source.xyz,
            target.xyz,
            pairs,
            distance=distance,
            k=config.ransac_modes,
            min_shift=5.0 * spacing,
            max_iterations=config.ransac_iterations,
            seed=pair_seed(seed, [t if flip else s], [s if flip else t]),
        )
        if forward is None:
            forward = transforms[0]
        poses.extend((np.linalg.inv(T) if flip else T, "ransac") for T in transforms)
    if config.sweep_modes:
        # the plane the best pose matched: the shared support of a symmetric middle
        moved = transform_xyz(a.xyz, forward)
        gap, index = cKDTree(b.xyz).query(moved, distance_upper_bound=distance)
        matched = np.unique(index[np.isfinite(gap)])
        if len(matched) >= 10:
            normal, _ = dominant_normal(b.node_normals[matched], seed=pair_seed(seed, [s], [t]))
            transforms, _ = plane_sweep(
                a.xyz,
                b.xyz,
                tilt=forward[:3, :3],
                normal=normal,
                lift=float(normal @ forward[:3, 3]),
                k=config.sweep_modes,
            )
            poses.extend((T, "sweep") for T in transforms)
    if config.sweep_modes:
        # each camera's own main plane on the other's: needs no registration to have worked
        tilt = rotation_between(a.normal, b.normal)
        transforms, _ = plane_sweep(
            a.xyz,
            b.xyz,
            tilt=tilt,
            normal=b.normal,
            lift=b.ground - ground_height(a.xyz @ tilt.T, b.normal),
            k=config.sweep_modes,
        )
        poses.extend((T, "sweep") for T in transforms)
    return poses


def _register_fn_poses(a, b, s, t, seed, register_fn, config):
    poses = []
    for source, target, flip in ((a, b, False), (b, a, True)):
        ids = ([t], [s]) if flip else ([s], [t])
        nodes_s, nodes_t = source.nodes, target.nodes
        results = [register_fn(nodes_s, nodes_t, pair_seed(seed, *ids))]
        if hasattr(register_fn, "hypotheses"):
            results = register_fn.hypotheses(
                nodes_s, nodes_t, pair_seed(seed, *ids), config.ransac_modes
            )
        for result in results:
            T = np.asarray(result.transform, np.float64)
            # a registration that failed its own verdict is no candidate (an identity "pose"
            # between clouds that share nothing can overlap by chance)
            if getattr(result, "success", True) and np.all(np.isfinite(T)):
                poses.append((np.linalg.inv(T) if flip else T, "register_fn"))
    return poses


def _same_pose(a, b, degrees=2.0, metres=0.05) -> bool:
    cosine = np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return bool(
        np.degrees(np.arccos(cosine)) <= degrees and np.linalg.norm(a[:3, 3] - b[:3, 3]) <= metres
    )
