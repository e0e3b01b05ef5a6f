"""Camera poses chosen by cycle consistency of pairwise hypotheses (beyond the paper).

A pairwise registration can win with a wrong pose: in a near-symmetric room a 90- or 180-degree
flip can have the higher fitness. Another camera exposes it: the true poses compose around a
cycle of cameras (a -> b -> c -> a) to the identity, a flip does not. ``choose_poses`` keeps every
hypothesis of every pair (both registration directions, and any further distinct hypotheses),
and places cameras one at a time from the reference, each time taking the candidate pose that
the most other paths agree with:

* a candidate pose of camera c comes from a placed camera p and a hypothesis c -> p;
* every other camera votes on it once: for, when one of its paths to the placed cameras (a
  hypothesis c -> q to a placed camera q, or a two-step path c -> d -> q through an unplaced
  camera d) agrees with the candidate within the tolerances; against, when none agrees and one
  made of accepted registrations disagrees;
* it is *confirmed* when another camera votes for it: the cycle c -> p -> ... -> q -> c closes.

A candidate needs more votes for than against (its own hypothesis counts as one), and an
accepted registration behind it: its own, or one on a path that confirms it (failed
registrations can agree with each other when a view resembles a real part of the scene, like a
ball and the room's sphere), or two near misses: its own hypothesis and a confirming path each
failed the verdict but matched at least ``NEAR_MISS_FITNESS`` of their nodes, and no accepted
registration votes against it. A camera that overlaps the others weakly fails the verdict
everywhere by a little (the slambook set's first view: 22-37 % of its nodes matched, the RMSE a
hair above the bound, its registrations to two cameras within 5 degrees / 20 cm of the truth;
2026-12-15, commits 955f86c and 9d3659b, the 2-core CPU VM);
a view unlike the scene matches few nodes (the unit test's ball: 10 %; 2026-12-15, commit 955f86c,
the 2-core CPU VM). Confirmed candidates are placed first. A camera with no such candidate stays
unplaced (None): never a guessed pose. Three cameras whose three registrations disagree (one of them
a flip) cannot say which one is wrong, and stay unplaced; a fourth camera, or the right pose among a
pair's lower-ranked hypotheses, decides.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# A failed registration that matched this many of its source nodes (the verdict wants 0.30, with
# an RMSE bound) is a near miss: see ``choose_poses``.
NEAR_MISS_FITNESS = 0.2


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """One pairwise estimate.

    Attributes:
      source, target: camera indices.
      transform: f64[4, 4] mapping source points into the target camera's frame.
      fitness: the registration's fitness (fraction of source nodes matched).
      success: whether the registration passed its label-free verdict.
    """

    source: int
    target: int
    transform: np.ndarray
    fitness: float
    success: bool


@dataclasses.dataclass(frozen=True)
class CyclePoses:
    """The outcome of ``choose_poses``.

    Attributes:
      poses: per camera f64[4, 4] camera -> reference, or None (not placed).
      confirmed: per camera bool: a cycle of cameras confirmed the chosen pose (the reference:
        True).
      agreeing: per camera the other cameras having a hypothesis that agrees with the chosen
        relative pose (within the tolerances).
      via: per camera the placed camera and the hypothesis index it was placed through (None for
        the reference and unplaced cameras).
    """

    poses: list
    confirmed: list
    agreeing: list
    via: list


def choose_poses(
    n_cams: int,
    hypotheses,
    *,
    reference: int = 0,
    rotation_tolerance: float = 5.0,
    translation_tolerance: float = 0.2,
    near_miss_fitness: float = NEAR_MISS_FITNESS,
) -> CyclePoses:
    """Place cameras from the reference with the cycle-consistent pairwise hypotheses.

    Args:
      n_cams: C, the number of cameras.
      hypotheses: ``Hypothesis`` items (any number per pair, either direction).
      reference: the camera whose pose is the identity.
      rotation_tolerance: degrees within which two poses of one camera agree.
      translation_tolerance: metres within which their camera centres agree.
      near_miss_fitness: a failed registration matching at least this fraction of its source
        nodes is a near miss; two that agree, with no accepted registration against, place a
        camera (``float("inf")``: only accepted registrations place one).

    Returns:
      A ``CyclePoses``.
    """
    if not 0 <= reference < n_cams:
        raise ValueError(f"reference must be a camera in 0..{n_cams - 1}; got {reference}")
    if not (rotation_tolerance > 0 and translation_tolerance > 0):
        raise ValueError("rotation_tolerance and translation_tolerance must be positive")
    hypotheses = list(hypotheses)
    links = _links(n_cams, hypotheses)
    tolerance = (float(rotation_tolerance), float(translation_tolerance))
    poses: list = [None] * n_cams
    confirmed = [False] * n_cams
    via: list = [None] * n_cams
    poses[reference], confirmed[reference] = np.eye(4), True
    while True:
        best = None
        for c in range(n_cams):
            if poses[c] is not None:
                continue
            for p, to_p, index in links[c]:
                if poses[p] is None:
                    continue
                candidate = poses[p] @ to_p
                key = _rank(
                    c, p, index, candidate, hypotheses, links, poses, tolerance, near_miss_fitness
                )
                if key is not None and (best is None or key > best[0]):
                    best = (key, c, p, index, candidate)
        if best is None:
            break
        key, c, p, index, candidate = best
        poses[c], confirmed[c], via[c] = candidate, key[0], (p, index)
    agreeing = _agreeing(links, poses, tolerance)
    for c in range(n_cams):
        # two other cameras agreeing with c close a cycle through c as well
        if poses[c] is not None and len(agreeing[c]) >= 2:
            confirmed[c] = True
    return CyclePoses(poses=poses, confirmed=confirmed, agreeing=agreeing, via=via)


def _links(n_cams, hypotheses):
    """Per camera c: ``(other, f64[4, 4] c -> other, hypothesis index)`` both ways round."""
    links = [[] for _ in range(n_cams)]
    for index, h in enumerate(hypotheses):
        transform = np.asarray(h.transform, np.float64)
        if h.source == h.target or not np.all(np.isfinite(transform)):
            continue
        links[h.source].append((h.target, transform, index))
        links[h.target].append((h.source, np.linalg.inv(transform), index))
    return links


def poses_agree(a, b, tolerance=(5.0, 0.2)) -> bool:
    """Whether two f64[4, 4] poses agree within ``(degrees, metres)`` (rotation angle between
    them, distance between their translations)."""
    rotation, translation = tolerance
    cosine = np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.degrees(np.arccos(cosine))
    return bool(angle <= rotation and np.linalg.norm(a[:3, 3] - b[:3, 3]) <= translation)


def _rank(c, p, index, candidate, hypotheses, links, poses, tolerance, near_miss):
    """The candidate's rank key ``(confirmed, margin, success, support)``, or None.

    Every other camera votes once: a placed camera q through its hypotheses with c, an unplaced
    camera d through the two-step paths c -> d -> q (q placed). It votes *for* when one of its
    paths agrees with the candidate (any hypothesis: a wrong pose rarely agrees by chance), and
    *against* when none does and one path is made of accepted registrations only (a failed
    registration is no evidence). The candidate's own hypothesis is one vote for. Allowed when
    the votes for outnumber those against, and either another camera confirms it or its own
    registration was accepted or an agreeing path is made of accepted registrations.
    """
    hypothesis = hypotheses[index]
    votes_for, votes_against = 1, 0
    accepted_confirmation = near_miss_confirmation = False
    support = float(hypothesis.fitness)
    for q in sorted({q for q, _, _ in links[c]} - {c, p}):
        agrees, accepted_disagree = False, False
        # each path: (pose of c, all of it accepted, fitness for the support, weakest fitness)
        if poses[q] is not None:
            paths = [
                (
                    poses[q] @ to_q,
                    hypotheses[k].success,
                    hypotheses[k].fitness,
                    hypotheses[k].fitness,
                )
                for other, to_q, k in links[c]
                if other == q
            ]
        else:
            paths = [
                (
                    poses[r] @ d_to_r @ to_q,
                    hypotheses[k].success and hypotheses[j].success,
                    0.0,
                    min(hypotheses[k].fitness, hypotheses[j].fitness),
                )
                for other, to_q, k in links[c]
                if other == q
                for r, d_to_r, j in links[q]
                if r != c and poses[r] is not None
            ]
        for pose, accepted, fitness, weakest in paths:
            if poses_agree(pose, candidate, tolerance):
                if not agrees:
                    support += float(fitness)
                agrees = True
                accepted_confirmation = accepted_confirmation or accepted
                near_miss_confirmation = near_miss_confirmation or weakest >= near_miss
            elif accepted:
                accepted_disagree = True
        if agrees:
            votes_for += 1
        elif accepted_disagree:
            votes_against += 1
    confirmed = votes_for >= 2
    margin = votes_for - votes_against
    # failed registrations can agree with each other when the view resembles a real part of
    # the scene (a ball on the room's sphere): an accepted registration must stand behind it,
    # or two near misses (each matching NEAR_MISS_FITNESS of its nodes) with nothing against
    near_misses = hypothesis.fitness >= near_miss and near_miss_confirmation and votes_against == 0
    if margin < 1 or not (hypothesis.success or accepted_confirmation or near_misses):
        return None
    return (confirmed, margin, bool(hypothesis.success), support)


def agreeing_cameras(n_cams: int, hypotheses, poses, tolerance=(5.0, 0.2)) -> list:
    """Per camera the other cameras with a hypothesis that agrees with the given poses.

    Args:
      n_cams: C.
      hypotheses: ``Hypothesis`` items.
      poses: per camera f64[4, 4] camera -> reference, or None.
      tolerance: ``(degrees, metres)`` within which a hypothesis agrees.

    Returns:
      A list of C sorted lists of camera indices (empty for an unplaced camera).
    """
    return _agreeing(_links(n_cams, list(hypotheses)), poses, tolerance)


def _agreeing(links, poses, tolerance):
    out = []
    for c, pose in enumerate(poses):
        agreeing = set()
        if pose is not None:
            for q, to_q, _ in links[c]:
                if poses[q] is not None and poses_agree(poses[q] @ to_q, pose, tolerance):
                    agreeing.add(q)
        out.append(sorted(agreeing))
    return out
