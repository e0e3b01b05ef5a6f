"""Global registration on feature correspondences: seeded RANSAC (one or several distinct
hypotheses), Open3D's RANSAC and Fast Global Registration, in the table ``GLOBAL_METHODS``.

Our RANSAC is written in numpy and draws its samples in vectorised batches from
``np.random.default_rng(seed)``, so its result does not depend on threads; Open3D's methods are
made reproducible by seeding Open3D's one generator under a lock (and one thread for its RANSAC).

A new method is one function of the prepared pair and one row of ``GLOBAL_METHODS``: ``register``,
``RegistrationConfig``, ``MapOptions`` and the command line's ``--method`` all read the table.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable

import numpy as np

from jaxgng._util.open3d import open3d, open3d_threads
from jaxgng.registration.inputs import MIN_POINTS

RANSAC_DISTANCE = 1.5  # inlier distance of a correspondence in RANSAC / FGR, in node spacings
REFIT_ROUNDS = 3  # least-squares refits of a RANSAC hypothesis on its inliers


def kabsch(source, target):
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
    within ``distance`` (ties: the smaller mean squared residual). It stops after
    ``max_iterations`` or once ``log(1 - confidence) / log(1 - w**3)`` iterations have run, ``w``
    being the best inlier ratio. The best hypothesis is then refitted on its inliers
    (``refit_on_inliers``: up to 3 rounds, each kept only if it loses no inlier).

    Args:
      source_xyz: f64[n, 3]; target_xyz: f64[m, 3].
      pairs: i64[k, 2] correspondences (source index, target index), k >= 3.
      distance: the inlier distance.

    Returns:
      ``(transform f64[4, 4], inliers, iterations)``.
    """
    transforms, inliers, iterations = ransac_hypotheses(
        source_xyz,
        target_xyz,
        pairs,
        distance=distance,
        k=1,
        seed=seed,
        max_iterations=max_iterations,
        confidence=confidence,
        edge_similarity=edge_similarity,
    )
    return transforms[0], int(inliers[0]), iterations


def ransac_hypotheses(
    source_xyz,
    target_xyz,
    pairs,
    *,
    distance: float,
    k: int = 5,
    min_angle_deg: float = 5.0,
    min_shift: float = math.inf,
    seed: int = 0,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
    edge_similarity: float = 0.9,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The best ``k`` distinct RANSAC hypotheses (the run of ``ransac_correspondences``).

    The same samples, checkers and stopping rule as ``ransac_correspondences`` (whose result is
    the first hypothesis here, bit for bit). Besides the best, the run keeps the best hypotheses
    that differ from every better kept one by more than ``min_angle_deg`` in rotation or by more
    than ``min_shift`` in where they put the centroid of the matched source points (greedy
    non-maximum suppression in rank order); each is then refitted on its inliers, and a refit
    that lands within those bounds of a better hypothesis is dropped.

    Args:
      source_xyz: f64[n, 3]; target_xyz: f64[m, 3].
      pairs: i64[c, 2] correspondences (source index, target index), c >= 3.
      distance: the inlier distance.
      k: the most hypotheses returned (>= 1).
      min_angle_deg, min_shift: how far apart two hypotheses must be (degrees; point units;
        the default ``min_shift=inf`` lets the rotation alone decide).
      seed, max_iterations, confidence, edge_similarity: as for ``ransac_correspondences``.

    Returns:
      ``(transforms f64[h, 4, 4], inliers i64[h], iterations)`` with 1 <= h <= k, ranked by
      inlier count (ties: smaller mean squared residual, then the earlier draw). With no valid
      sample the one hypothesis is the identity with 0 inliers.
    """
    pairs = np.asarray(pairs, dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or len(pairs) < MIN_POINTS:
        raise ValueError(f"RANSAC needs at least 3 correspondences [k, 2]; got {pairs.shape}")
    if not (isinstance(k, (int, np.integer)) and not isinstance(k, bool) and k >= 1):
        raise ValueError(f"k must be a positive integer; got {k!r}")
    matched_source = np.asarray(source_xyz, np.float64)[pairs[:, 0]]
    matched_target = np.asarray(target_xyz, np.float64)[pairs[:, 1]]
    centre = matched_source.mean(axis=0)
    apart = DistinctPoses(centre, min_angle_deg, min_shift)
    count = len(pairs)
    rng = np.random.default_rng(seed)
    batch = int(min(4096, max(256, 4_000_000 // count)))
    squared = distance * distance
    # the kept hypotheses, best first: rotations, translations, inlier counts, mean errors
    pool = (np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0))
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
        rotation, translation = kabsch(p[ok], q[ok])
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
        best_before = pool[2][0] if len(pool[2]) else 0
        pool = _keep_best(pool, (rotation, translation, counts, errors), k, apart)
        if pool[2][0] > best_before:
            ratio = pool[2][0] / count
            if ratio >= 1.0:
                needed = 0
            elif ratio > 0.0:
                needed = math.log(1.0 - confidence) / math.log(1.0 - ratio**3)
    if len(pool[2]) == 0:
        return np.eye(4)[None], np.zeros(1, np.int64), iterations
    transforms, inliers = [], []
    for rotation, translation in zip(pool[0], pool[1]):
        rotation, translation, kept = refit_on_inliers(
            matched_source, matched_target, rotation, translation, squared
        )
        if any(apart.close(rotation, translation, T[:3, :3], T[:3, 3]) for T in transforms):
            continue  # the refit joined a better hypothesis
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rotation, translation
        transforms.append(transform)
        inliers.append(kept)
    return np.stack(transforms), np.asarray(inliers, np.int64), iterations


def dominant_normal(normals, *, angle_deg: float = 10.0, candidates: int = 400, seed: int = 0):
    """The direction most unit normals f64[n, 3] lie within ``angle_deg`` of (either sign).

    Returns:
      ``(normal f64[3], fraction)``: the mean of those normals (signs aligned to the first
      candidate's) and the fraction of ``normals`` they are.
    """
    normals = np.asarray(normals, np.float64)
    if normals.ndim != 2 or normals.shape[1] != 3 or len(normals) == 0:
        raise ValueError(f"normals must be [n >= 1, 3]; got {normals.shape}")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(normals), size=min(len(normals), candidates), replace=False)
    near = np.abs(normals[pick] @ normals.T) >= math.cos(math.radians(angle_deg))
    best = normals[pick[int(np.argmax(near.sum(axis=1)))]]
    close = np.abs(normals @ best) >= math.cos(math.radians(angle_deg))
    aligned = normals[close] * np.sign(normals[close] @ best)[:, None]
    mean = aligned.sum(axis=0)
    return mean / np.linalg.norm(mean), float(close.mean())


def rotation_about(axis, angles):
    """f64[b, 3, 3]: rotations by ``angles`` f64[b] (radians) about the unit ``axis`` f64[3]."""
    x, y, z = np.asarray(axis, np.float64)
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    angles = np.asarray(angles, np.float64)[:, None, None]
    return np.eye(3) + np.sin(angles) * cross + (1.0 - np.cos(angles)) * (cross @ cross)


def ground_height(xyz, normal, bin_size: float = 0.01) -> float:
    """The most common height of the points f64[n, 3] along ``normal`` (bins of ``bin_size``):
    the plane that most of them lie on (a floor, for a camera above it)."""
    height = np.asarray(xyz, np.float64) @ np.asarray(normal, np.float64)
    counts, edges = np.histogram(height, bins=max(10, int(np.ptp(height) / bin_size) + 1))
    return float(edges[np.argmax(counts)] + 0.5 * (edges[1] - edges[0]))


def rotation_between(a, b) -> np.ndarray:
    """f64[3, 3]: the smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    a = np.asarray(a, np.float64) / np.linalg.norm(a)
    b = np.asarray(b, np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    sine, cosine = np.linalg.norm(axis), float(a @ b)
    if sine < 1e-12:
        if cosine > 0:
            return np.eye(3)
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(a, helper)
        return rotation_about(axis / np.linalg.norm(axis), [np.pi])[0]
    return rotation_about(axis / sine, [math.atan2(sine, cosine)])[0]


def plane_sweep(
    source_xyz,
    target_xyz,
    *,
    tilt,
    normal,
    lift: float,
    k: int = 6,
    cell: float = 0.08,
    step_deg: float = 5.0,
    separation_deg: float = 15.0,
    layer: float = 0.3,
    band: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Poses that keep one plane, found by sweeping the turn about its normal (no features).

    A symmetric part of a scene (a square table on a square rug) makes feature RANSAC find its
    symmetric images (turned by 90 or 180 degrees about the table's axis) and rarely the true
    pose, whose inliers are few. Those images and the truth share the supporting plane: they
    differ by a turn about its normal and a shift in it. After ``tilt`` (which puts the source's
    plane normal on ``normal``) and ``lift`` (the shift along it that puts the source's plane on
    the target's), a pose of the family is a turn about ``normal`` and an in-plane shift. For each
    turn in steps of ``step_deg``, both point sets are drawn as occupancy grids of ``cell``
    metres, one grid per ``layer`` of height above or below the target's most common height
    (the plane itself, within ``band``, left out: a floor says nothing about the turn), and the
    shift is the peak of their cross-correlation (FFT) summed over the layers: the number of
    cells both occupy. Turns whose peaks lie within ``separation_deg`` of a better one are the
    same mode. The truth is among the modes even when the symmetric middle of a room outscores
    it, because every turn is tried; a dense check tells them apart. Each mode's turn is then
    interpolated between the steps (a parabola through its score and its neighbours') and its
    shift between the cells, at that turn: the steps alone would leave poses 2 deg / 10 cm off
    (2026-12-20, commit b9a7846, the 2-core CPU VM).

    Args:
      source_xyz: f64[n, 3]; target_xyz: f64[m, 3] (e.g. two maps' nodes).
      tilt: f64[3, 3]; normal: f64[3] unit, target frame; lift: metres along ``normal``.
      k: the most modes returned.

    Returns:
      ``(transforms f64[h, 4, 4], scores f64[h])``, h <= k, best first.
    """
    normal = np.asarray(normal, np.float64)
    normal = normal / np.linalg.norm(normal)
    tilt = np.asarray(tilt, np.float64)
    source = np.asarray(source_xyz, np.float64) @ tilt.T
    target = np.asarray(target_xyz, np.float64)
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    first = np.cross(normal, helper)
    first /= np.linalg.norm(first)
    plane = np.stack([first, np.cross(normal, first)], axis=1)  # f64[3, 2]
    height_t = target @ normal
    ground = ground_height(target, normal)
    layers = 6

    def layer_of(height):
        relative = height - ground
        index = np.floor(relative / layer).astype(np.int64) + layers // 2
        keep = (np.abs(relative) > band) & (index >= 0) & (index < layers)
        return index, keep

    layer_t, keep_t = layer_of(height_t)
    layer_s, keep_s = layer_of(source @ normal + lift)
    # a layer only one side fills adds nothing to the correlation: drawn once, as zeros
    shared = np.intersect1d(layer_t[keep_t], layer_s[keep_s])
    slot = np.full(layers, -1)
    slot[shared] = np.arange(len(shared))
    layers = max(1, len(shared))
    keep_t &= slot[np.clip(layer_t, 0, len(slot) - 1)] >= 0
    keep_s &= slot[np.clip(layer_s, 0, len(slot) - 1)] >= 0
    layer_t, layer_s = (
        slot[np.clip(layer_t, 0, len(slot) - 1)],
        slot[np.clip(layer_s, 0, len(slot) - 1)],
    )
    flat_t, flat_s = target @ plane, source @ plane
    extent = np.ptp(flat_t, axis=0).max() + np.ptp(flat_s, axis=0).max()
    size = int(min(512, 2 ** np.ceil(np.log2(max(extent / cell + 2, 16)))))

    def grid(flat, index, keep):
        origin = flat[keep].mean(axis=0) - 0.5 * size * cell if keep.any() else np.zeros(2)
        cells = np.floor((flat - origin) / cell).astype(np.int64)
        inside = keep & np.all((cells >= 0) & (cells < size), axis=1)
        image = np.zeros((layers, size, size))
        image[index[inside], cells[inside, 0], cells[inside, 1]] = 1.0
        return np.fft.rfft2(image), origin

    spectrum_t, origin_t = grid(flat_t, layer_t, keep_t)

    def peak(degrees):
        """(score, shift f64[2]) of the best in-plane shift at a turn, the shift to a fraction
        of a cell (a parabola through the peak and its neighbours, per axis)."""
        angle = np.radians(degrees)
        turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        spectrum_s, origin_s = grid(flat_s @ turn.T, layer_s, keep_s)
        correlation = np.fft.irfft2((spectrum_t * np.conj(spectrum_s)).sum(axis=0), s=(size, size))
        du, dv = np.unravel_index(int(np.argmax(correlation)), correlation.shape)
        best = correlation[du, dv]
        offset = [
            _vertex(correlation[(du - 1) % size, dv], best, correlation[(du + 1) % size, dv]),
            _vertex(correlation[du, (dv - 1) % size], best, correlation[du, (dv + 1) % size]),
        ]
        du = du - size if du >= size // 2 else du
        dv = dv - size if dv >= size // 2 else dv
        cells = np.array([du, dv], np.float64) + offset
        return float(best), origin_t - origin_s + cell * cells

    turns = np.arange(0.0, 360.0, step_deg)
    scores = np.array([peak(degrees)[0] for degrees in turns])
    chosen = []
    for index in np.argsort(-scores, kind="stable"):
        if len(chosen) == k:
            break
        gap = [abs((turns[index] - turns[other] + 180.0) % 360.0 - 180.0) for _, other in chosen]
        if all(g > separation_deg for g in gap):
            chosen.append((float(scores[index]), int(index)))
    transforms = np.tile(np.eye(4), (len(chosen), 1, 1))
    for row, (_, index) in enumerate(chosen):
        # the turn to a fraction of a step (a parabola through the scores beside it), then the
        # shift at that turn: the sweep's own steps would leave poses 2 deg / 10 cm off (2026-12-20,
        # commit b9a7846, the 2-core CPU VM)
        around = scores[(index - 1) % len(turns)], scores[index], scores[(index + 1) % len(turns)]
        degrees = turns[index] + step_deg * _vertex(*around)
        _, shift = peak(degrees)
        transforms[row, :3, :3] = rotation_about(normal, [np.radians(degrees)])[0] @ tilt
        transforms[row, :3, 3] = plane @ shift + lift * normal
    return transforms, np.array([score for score, _ in chosen])


def _vertex(left, middle, right) -> float:
    """Where a parabola through (-1, left), (0, middle), (1, right) peaks, within [-0.5, 0.5]
    (0 when it does not curve down)."""
    curve = left - 2.0 * middle + right
    if curve >= 0.0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / curve, -0.5, 0.5))


def refit_on_inliers(source, target, rotation, translation, squared, rounds: int = REFIT_ROUNDS):
    """Least-squares refits of a pose on its inliers, each kept only if it loses no inlier.

    Args:
      source, target: f64[c, 3] matched points; rotation f64[3, 3], translation f64[3].
      squared: the squared inlier distance.
      rounds: the most refits; it stops early when a refit would lose inliers (the previous
        pose is kept) or the inlier set no longer changes.

    Returns:
      ``(rotation, translation, inliers)``: the last pose that lost no inlier and its count.
    """
    inlier = np.sum((source @ rotation.T + translation - target) ** 2, axis=1) < squared
    for _ in range(rounds):
        if np.sum(inlier) < MIN_POINTS:
            break
        fitted = kabsch(source[inlier][None], target[inlier][None])
        new_rotation, new_translation = fitted[0][0], fitted[1][0]
        residual = np.sum((source @ new_rotation.T + new_translation - target) ** 2, axis=1)
        new_inlier = residual < squared
        if np.sum(new_inlier) < np.sum(inlier):
            break  # the refit lost inliers: keep the previous pose
        unchanged = np.array_equal(new_inlier, inlier)
        rotation, translation, inlier = new_rotation, new_translation, new_inlier
        if unchanged:
            break
    return rotation, translation, int(np.sum(inlier))


class DistinctPoses:
    """When two poses count as the same hypothesis: a rotation angle of at most ``min_angle_deg``
    between them and at most ``min_shift`` between where they put ``centre`` f64[3]."""

    def __init__(self, centre, min_angle_deg: float, min_shift: float):
        self.centre = centre
        self.cos_min = math.cos(math.radians(min_angle_deg))
        self.min_shift = float(min_shift)

    def close_many(self, rotation, translation, rotations, translations):
        """bool[b]: which of the b poses are within the bounds of the one pose."""
        cos = (np.einsum("ij,bij->b", rotation, rotations) - 1.0) / 2.0
        shift = np.linalg.norm(
            (rotations - rotation) @ self.centre + (translations - translation), axis=1
        )
        return (cos >= self.cos_min) & (shift <= self.min_shift)

    def close(self, rotation, translation, other_rotation, other_translation) -> bool:
        return bool(
            self.close_many(rotation, translation, other_rotation[None], other_translation[None])[0]
        )


def _keep_best(pool, batch, k, apart):
    """The best ``k`` mutually distinct hypotheses of the pool and a batch (pool first on ties)."""
    rotations, translations, counts, errors = (np.concatenate([a, b]) for a, b in zip(pool, batch))
    order = np.lexsort((np.arange(len(counts)), errors, -counts))
    if k == 1:
        chosen = order[:1]
    else:
        chosen, free = [], np.ones(len(order), bool)
        for _ in range(k):
            left = np.flatnonzero(free)
            if len(left) == 0:
                break
            top = order[left[0]]
            chosen.append(top)
            free &= ~apart.close_many(
                rotations[top], translations[top], rotations[order], translations[order]
            )
            free[left[0]] = False
        chosen = np.asarray(chosen)
    return rotations[chosen], translations[chosen], counts[chosen], errors[chosen]


# Open3D's random generator is one per process: seeding it and drawing from it must not
# interleave with another thread's seed and draws (build_map runs pairs in threads), or a
# seeded Open3D RANSAC / FGR would depend on the timing of the others.
_OPEN3D_RANDOM = threading.Lock()


def open3d_ransac(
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
    """Open3D's feature-matching RANSAC with our checkers: ``(transform f64[4, 4], inliers)``."""
    o3d = open3d()
    reg = o3d.pipelines.registration
    # Open3D draws its samples from one shared generator across OpenMP threads, so only a
    # single thread makes the draw order (and the result) reproducible.
    with _OPEN3D_RANDOM, open3d_threads(1):
        o3d.utility.random.seed(int(seed))
        result = reg.registration_ransac_based_on_feature_matching(
            source_cloud,
            target_cloud,
            to_feature(source_features),
            to_feature(target_features),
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


def fgr(source_cloud, target_cloud, source_features, target_features, *, distance, seed):
    """Open3D's Fast Global Registration: ``(transform f64[4, 4], inliers)``."""
    o3d = open3d()
    reg = o3d.pipelines.registration
    option = reg.FastGlobalRegistrationOption(maximum_correspondence_distance=distance)
    with _OPEN3D_RANDOM:
        o3d.utility.random.seed(int(seed))
        result = reg.registration_fgr_based_on_feature_matching(
            source_cloud,
            target_cloud,
            to_feature(source_features),
            to_feature(target_features),
            option,
        )
    return np.asarray(result.transformation), len(result.correspondence_set)


def to_feature(features):
    """An Open3D ``Feature`` from f64[n, F] features."""
    o3d = open3d()
    feature = o3d.pipelines.registration.Feature()
    feature.data = np.ascontiguousarray(np.asarray(features, np.float64).T)
    return feature


@dataclasses.dataclass(frozen=True)
class GlobalMethod:
    """A global registration method, as ``register`` runs it.

    Attributes:
      run: ``run(pair, distance, seed, config) -> (transform f64[4, 4], inliers, iterations)``
        on a pair prepared by ``register``: ``pair.source`` / ``pair.target`` f[n, F] points,
        ``pair.pairs`` i32[k, 2] feature matches (source, target), ``pair.clouds`` and
        ``pair.features`` the same as Open3D objects; ``distance`` the inlier distance in
        metres, ``seed`` an int, ``config`` the ``RegistrationConfig``. ``iterations`` is 0 for
        a method that does not count them.
      hypotheses: whether ``register_hypotheses`` can use it (several distinct poses).
      summary: what it is, in a few words (``--help``, docs).
    """

    run: Callable
    hypotheses: bool
    summary: str


def _run_ransac(pair, distance, seed, config):
    return ransac_correspondences(
        pair.source[:, :3],
        pair.target[:, :3],
        pair.pairs,
        distance=distance,
        seed=seed,
        max_iterations=config.max_iterations,
        confidence=config.confidence,
    )


def _run_open3d_ransac(pair, distance, seed, config):
    transform, inliers = open3d_ransac(
        *pair.clouds,
        *pair.features,
        distance=distance,
        seed=seed,
        max_iterations=config.max_iterations,
        confidence=config.confidence,
        mutual=config.mutual,
    )
    return transform, inliers, 0


def _run_fgr(pair, distance, seed, config):
    transform, inliers = fgr(*pair.clouds, *pair.features, distance=distance, seed=seed)
    return transform, inliers, 0


GLOBAL_METHODS = {
    "ransac": GlobalMethod(_run_ransac, True, "our seeded RANSAC (bit-reproducible)"),
    "open3d_ransac": GlobalMethod(_run_open3d_ransac, False, "Open3D's RANSAC, one thread"),
    "fgr": GlobalMethod(_run_fgr, False, "Open3D's Fast Global Registration"),
}
METHODS = tuple(GLOBAL_METHODS)
