"""The pairwise registrations every calibration strategy runs, and their scores.

The registrations of a round run concurrently (``MapOptions.workers``, a thread or process
pool). Each pair's seed comes from the pair's identity (``pair_seed``), and results are collected
in a fixed pair order, so the maps, poses and tables do not depend on the worker count or on
which pair finishes first (docs/scale.md).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from jaxgng._util.geometry import move, spacing
from jaxgng._util.open3d import open3d
from jaxgng._util.renamed import renamed_function
from jaxgng.registration import node_spacing, refine_colored_icp, register, register_hypotheses


def color_fitness(source, target, transform, distance: float, *, tolerance: float = 0.1):
    """How well a registration agrees in colour as well as in geometry.

    Args:
      source: f[n, 3 | 6] points or nodes; target: f[m, 3 | 6].
      transform: f64[4, 4] source -> target.
      distance: the inlier distance (metres).
      tolerance: largest RGB distance (Euclidean, colours in [0, 1]) of a colour match.

    Returns:
      ``(fitness, agreement)``: the fraction of source points with a target point within
      ``distance`` and within ``tolerance`` in colour, and that count over the geometric inliers
      (1.0 without colours or inliers).
    """
    from scipy.spatial import cKDTree

    source, target = np.asarray(source), np.asarray(target)
    moved = move(source[:, :3], transform)
    nearest, index = cKDTree(target[:, :3]).query(moved, k=1)
    inlier = nearest < distance
    if source.shape[1] < 6 or target.shape[1] < 6:
        return float(inlier.mean()), 1.0
    same = np.linalg.norm(source[:, 3:6] - target[index, 3:6], axis=1) < tolerance
    matched = inlier & same
    agreement = float(matched.sum() / inlier.sum()) if inlier.any() else 1.0
    return float(matched.mean()), agreement


@dataclasses.dataclass(frozen=True)
class DefaultRegister:
    """``jaxgng.registration.register`` with ``method``: a class, so worker processes can unpickle
    it."""

    method: str

    def __call__(self, source, target, seed):
        return register(source, target, seed=int(seed), method=self.method)

    def hypotheses(self, source, target, seed, k):
        """Up to ``k`` distinct refined RANSAC hypotheses, the first one ``self(...)``'s."""

        if self.method != "ransac":
            raise ValueError(f'pair_hypotheses > 1 needs method="ransac"; got {self.method!r}')
        return register_hypotheses(source, target, k, seed=int(seed))


def pair_seed(seed: int, source_cameras, target_cameras) -> int:
    """The seed of one pairwise registration, from the pair's identity alone.

    The rule: the first 32-bit word of ``numpy.random.SeedSequence([seed mod 2**64, len(S),
    *S, len(T), *T])``, shifted right by one bit (so that it fits a signed 32-bit int), where
    ``S`` and ``T`` are the sorted camera indices of the source and target groups. It does not
    depend on the round, the order the pairs are run in, or the number of workers, and the two
    directions of a pair get different seeds.

    Args:
      seed: the run's integer seed.
      source_cameras, target_cameras: iterables of camera indices of the two groups.

    Returns:
      An int in [0, 2**31).
    """
    source, target = sorted(map(int, source_cameras)), sorted(map(int, target_cameras))
    entropy = [int(seed) % 2**64, len(source), *source, len(target), *target]
    word = np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint32)[0]
    return int(word) >> 1


def _start_worker() -> None:
    """A worker process's start: load Open3D once, before its first pair is timed."""

    open3d()


def _register_pair(register_fn, source_nodes, target_nodes, seed, hypotheses=1) -> dict:
    """One registration and its colour check; module-level so that process pools can run it.

    With ``hypotheses`` > 1 and a ``register_fn.hypotheses(source, target, seed, k)`` method
    (``DefaultRegister``'s), the first result is the registration and the others, further
    distinct hypotheses of the pair, are kept as ``alternatives`` for the cycle check.
    """
    tick = time.perf_counter()
    others = []
    if hypotheses > 1 and hasattr(register_fn, "hypotheses"):
        result, *others = register_fn.hypotheses(source_nodes, target_nodes, seed, hypotheses)
    else:
        result = register_fn(source_nodes, target_nodes, seed)
    took = time.perf_counter() - tick
    alternatives = [
        {
            "transform": np.asarray(other.transform, np.float64).tolist(),
            "fitness": float(other.fitness),
            "success": bool(other.success),
        }
        for other in others
        if np.all(np.isfinite(other.transform))
    ]
    transform = np.asarray(result.transform, np.float64)
    finite = bool(np.all(np.isfinite(transform)))
    score, agreement = float(result.fitness), 1.0
    inliers = getattr(result, "global_inliers", None)
    # the paper's score: RANSAC's inlier count over the source nodes (Open3D's RANSAC fitness)
    ransac_fitness = float(inliers) / len(source_nodes) if inliers else float(result.fitness)
    if finite:
        distance = getattr(result, "eval_distance", None) or spacing(target_nodes[:, :3])
        score, agreement = color_fitness(source_nodes, target_nodes, transform, distance)
    return {
        "seed": int(seed),
        "transform": transform,
        "finite": finite,
        "fitness": float(result.fitness),
        "color_fitness": score,
        "color_agreement": agreement,
        "ransac_fitness": ransac_fitness,
        "inlier_rmse": float(result.inlier_rmse),
        "success": bool(result.success),
        "seconds": took,
        "alternatives": alternatives,
    }


def default_refine():
    def refine(source, target, init):
        gap = max(node_spacing(source), node_spacing(target))
        return refine_colored_icp(source, target, init, distance=gap, scales=(2.0, 1.0))

    return refine


colour_fitness = renamed_function(color_fitness, "colour_fitness")  # the old spelling, deprecated
