"""The cameras' poses chosen as one consistent configuration (the ``"verified"`` strategy).

Each pair of cameras comes with a few checked candidate poses (``jaxgng.calibration.candidates``). A
*configuration* gives some cameras a pose in the reference camera's frame; it is *valid* when
each of its cameras, against all the others placed, contradicts at most ``max_contradiction`` of
the points they see (``jaxgng.calibration.visibility``: points in free space, or on surfaces seen
from their back) and overlaps one of them by at least ``min_overlap``. Its score, over all its
pairs of cameras, is the number of matched points that also agree in colour (all matched points for
clouds without colour) less ``REFUTE`` times the contradicting ones: along a flat overlap (a
floor, a table top) geometry hardly tells a pose slid by 20 cm from the truth, its texture
does, and a flip's colours disagree; a rival just under the contradiction bound loses to a pose
that contradicts nothing.

A beam search builds configurations from the reference: each step adds one camera at a pose
composed from a pair candidate with a camera already placed, checked against every camera
placed; the ``BEAM`` best configurations of each size go on. The chosen configuration places the
most cameras, then scores highest. Greedy placement is not enough: in a symmetric room a flip of
one camera can overlap the reference better than the truth does and contradict nothing the
reference sees; only the cameras placed after it show it wrong, and by then a greedy choice is
made. The search keeps the flip's configuration beside the truth's until it cannot grow.

A camera is *ambiguous* when another configuration that places as many cameras gives it (or
the group it moves with) a different pose, and scores on the pairs of those cameras at least
``ambiguity`` of the chosen one: nothing seen tells them apart. It is left unplaced, and its
report says so. The other unplaced cameras are ``"contradicted"`` (every pose found puts points
in the free space of the placed cameras) or ``"unconnected"`` (no pose overlaps them enough).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
from contextlib import nullcontext

import numpy as np

from jaxgng.calibration.visibility import MIN_SEEN, Agreement

# Two candidate poses of one camera within these bounds are the same placement ...
SAME_POSE = (3.0, 0.10)  # degrees, metres
# ... and within these the same mode (degrees, and metres between where the two put the camera's
# own points, its view's centroid): not a rival placement but the same one less converged (a
# pair ICP on a mostly flat overlap can stop 10-20 cm or 10 degrees apart, measured 2026-12-20,
# commit b9a7846, the 2-core CPU VM; 10 degrees about a
# table 2 m away moves the camera centre 35 cm, its view 5 cm). Symmetric flips are 60-180
# degrees apart.
SAME_MODE = (15.0, 0.30)
BEAM = 12  # configurations of each size kept by the search
REFUTE = 5.0  # matched points one contradicting point cancels in a configuration's score
STRIDE = 2  # the search compares every second point of each view (the final check: all)


@dataclasses.dataclass(frozen=True)
class Placement:
    """The outcome of ``place_cameras``.

    Attributes:
      poses: per camera f64[4, 4] camera -> reference, or None.
      status: per camera ``"reference"``, ``"placed"``, ``"ambiguous"``, ``"contradicted"`` or
        ``"unconnected"``.
      reasons: per camera a sentence saying why it is not placed (empty when placed).
      scores: per camera a dict for its chosen (or best) pose: ``overlap`` (matched over
        compared points, against the other placed cameras), ``pair_overlap`` (the largest with
        one of them), ``contradiction`` (the largest with one of them), ``colour`` (of the
        matched, the fraction that agree in colour) and ``runner_up`` (the best other
        configuration's score on this camera's pairs over the chosen one's, or None); None for
        the reference.
      configurations: the configurations the search ended with (valid, unable to grow).
    """

    poses: list
    status: list
    reasons: list
    scores: list
    configurations: int


def choose_reference(n_cams, candidates, config) -> int:
    """The lowest camera of the largest group joined by acceptable pair candidates (ties: the
    group holding the lowest camera)."""
    parent = list(range(n_cams))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for (s, t), found in candidates.items():
        if any(acceptable(c, config) for c in found):
            parent[root(s)] = root(t)
    groups: dict[int, list[int]] = {}
    for c in range(n_cams):
        groups.setdefault(root(c), []).append(c)
    largest = max(groups.values(), key=lambda members: (len(members), -min(members)))
    return min(largest)


def acceptable(candidate, config) -> bool:
    """Whether a pair candidate could place a camera on its own evidence."""
    return (
        candidate.contradiction <= config.max_contradiction
        and candidate.overlap >= config.min_overlap
    )


class _Search:
    """Distinct poses per camera, and the dense check of two placed cameras, cached."""

    def __init__(self, views, candidates, reference, config, distance):
        self.views, self.candidates, self.config = views, candidates, config
        self.distance = distance
        self.reference = reference
        self.poses: list[list[np.ndarray]] = [[] for _ in views]  # camera -> distinct poses
        self.centroids = [view.points.mean(axis=0) for view in views]
        self.pair_cache: dict = {}
        self.pose_id(reference, np.eye(4))

    def pose_id(self, c, pose) -> int:
        for index, known in enumerate(self.poses[c]):
            if _same(pose, known):
                return index
        self.poses[c].append(pose)
        return len(self.poses[c]) - 1

    def same_mode(self, c, i, j) -> bool:
        """Whether poses ``i`` and ``j`` of camera ``c`` are the same placement, less or more
        converged (``SAME_MODE``): rotations within its degrees, and the camera's view centroid
        put within its metres."""
        a, b = self.poses[c][i], self.poses[c][j]
        angle, _ = _difference(a, b)
        centre = self.centroids[c]
        gap = np.linalg.norm((a[:3, :3] - b[:3, :3]) @ centre + a[:3, 3] - b[:3, 3])
        return angle <= SAME_MODE[0] and gap <= SAME_MODE[1]

    def pair(self, c, i, q, j) -> Agreement:
        """``c`` at pose ``i`` against ``q`` at pose ``j``, both directions."""
        key = _pair_key(c, i, q, j)
        if key not in self.pair_cache:
            self.pair_cache[key] = self._compare(key)
        return self.pair_cache[key]

    def _compare(self, key) -> Agreement:
        a, ia, b, ib = key
        relative = np.linalg.inv(self.poses[b][ib]) @ self.poses[a][ia]
        forward = self.views[a].agreement(self.views[b], relative, self.distance, STRIDE)
        backward = self.views[b].agreement(
            self.views[a], np.linalg.inv(relative), self.distance, STRIDE
        )
        return forward + backward

    def prefetch(self, trials, pool) -> None:
        """Compute the pair checks that ``against`` will need for ``(c, i, state)`` trials, on
        ``pool``'s threads (the KD-tree queries let go of the GIL); the same values as one at a
        time, so the search does not depend on the threads."""
        keys = {}
        for c, i, state in trials:
            for q, j in state.items():
                key = _pair_key(c, i, q, j)
                if q != c and key not in self.pair_cache:
                    keys[key] = None
        if pool is None or len(keys) < 2:
            return
        for key, agreement in zip(keys, pool.map(self._compare, keys)):
            self.pair_cache[key] = agreement

    def options(self, c, state) -> list[int]:
        """The distinct pose ids of camera ``c`` that pair candidates with placed cameras give."""
        ids = []
        for (s, t), found in self.candidates.items():
            if c not in (s, t):
                continue
            other = t if s == c else s
            if other not in state:
                continue
            base = self.poses[other][state[other]]
            for candidate in found:
                to_other = candidate.transform if s == c else np.linalg.inv(candidate.transform)
                index = self.pose_id(c, base @ to_other)
                if index not in ids:
                    ids.append(index)
        return ids

    def against(self, c, i, state) -> tuple[Agreement, float, float]:
        """``c`` at pose ``i`` against every camera of ``state``: the summed agreement, the
        largest overlap with one of them and the largest contradiction of one of them (counted
        over at least ``MIN_SEEN`` seen points)."""
        total, best, worst = Agreement(), 0.0, 0.0
        for q, j in state.items():
            if q == c:
                continue
            agreement = self.pair(c, i, q, j)
            total = total + agreement
            best = max(best, agreement.overlap)
            worst = max(worst, agreement.contradicting / max(agreement.seen, MIN_SEEN))
        return total, best, worst

    def valid(self, best, worst) -> bool:
        """Each pair contradicts at most ``max_contradiction`` (a sum over pairs would let the
        cameras that moved with a flip outvote the one that sees it), and one overlaps."""
        return worst <= self.config.max_contradiction and best >= self.config.min_overlap


def place_cameras(
    views, candidates, reference: int, config, distance: float, workers: int = 1
) -> Placement:
    """Choose the cameras' poses as one consistent configuration (see the module docstring).

    Args:
      views: per camera a ``jaxgng.calibration.visibility.CameraView``.
      candidates: per unordered pair ``(s, t)``, s < t, a list of ``PairCandidate``.
      reference: the camera whose pose is the identity.
      config: a ``VerificationConfig``.
      distance: the match distance (metres) of the dense checks.
      workers: threads for the dense checks; the result does not depend on it.

    Returns:
      A ``Placement``.
    """
    with concurrent.futures.ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        return _place(views, candidates, reference, config, distance, pool)


def _place(views, candidates, reference, config, distance, pool) -> Placement:
    n_cams = len(views)
    search = _Search(views, candidates, reference, config, distance)
    start = {reference: 0}
    layer = [(0, start)]
    ended = []  # (score, state): valid configurations that could not grow
    while layer:
        search.prefetch(
            [
                (c, i, state)
                for _, state in layer
                for c in range(n_cams)
                if c not in state
                for i in search.options(c, state)
            ],
            pool,
        )
        children = {}
        for score, state in layer:
            grown = False
            for c in range(n_cams):
                if c in state:
                    continue
                for i in search.options(c, state):
                    total, best, worst = search.against(c, i, state)
                    if not search.valid(best, worst):
                        continue
                    grown = True
                    child = dict(state)
                    child[c] = i
                    key = tuple(sorted(child.items()))
                    children.setdefault(key, (score + _support(total), child))
            if not grown:
                ended.append((score, state))
        ranked = sorted(children.values(), key=lambda item: (-item[0], sorted(item[1].items())))
        layer = ranked[:BEAM]
    ended.sort(key=lambda item: (-len(item[1]), -item[0], sorted(item[1].items())))
    _, chosen = ended[0]
    ambiguous = _ambiguous(search, chosen, ended)
    placed = {c: i for c, i in chosen.items() if c not in ambiguous}
    poses: list = [None] * n_cams
    for c, i in placed.items():
        poses[c] = search.poses[c][i]
    status, reasons, scores = [], [], []
    for c in range(n_cams):
        if c == reference:
            status.append("reference")
            reasons.append("")
            scores.append(None)
        elif c in placed:
            total, best, worst = search.against(c, placed[c], placed)
            status.append("placed")
            reasons.append("")
            scores.append(_scores(total, best, worst, None))
        elif c in ambiguous:
            ratio, reason = ambiguous[c]
            status.append("ambiguous")
            reasons.append(reason)
            total, best, worst = search.against(c, chosen[c], placed)
            scores.append(_scores(total, best, worst, ratio))
        else:
            outcome = _why_not(search, c, placed)
            status.append(outcome[0])
            reasons.append(outcome[1])
            scores.append(outcome[2])
    return Placement(
        poses=poses, status=status, reasons=reasons, scores=scores, configurations=len(ended)
    )


def _pair_key(c, i, q, j) -> tuple:
    return (c, i, q, j) if c < q else (q, j, c, i)


def _ambiguous(search, chosen, ended) -> dict:
    """Cameras whose pose another configuration (placing as many) gives differently at a score
    within ``ambiguity``: camera -> (score ratio, the reason)."""
    out: dict = {}
    for _, other in ended[1:]:
        if len(other) < len(chosen):
            break  # sorted: the rest place fewer cameras
        moved = {
            c
            for c in set(chosen) | set(other)
            if c not in chosen or c not in other or not search.same_mode(c, chosen[c], other[c])
        }
        if not moved:
            continue
        ratio = max(_score_on(search, other, moved), 0.0) / max(_score_on(search, chosen, moved), 1)
        if ratio < search.config.ambiguity:
            continue
        for c in sorted(moved):
            if c not in chosen or c in out:
                continue
            if c in other:
                angle, shift = _difference(search.poses[c][chosen[c]], search.poses[c][other[c]])
                reason = (
                    f"ambiguous: two poses {angle:.0f} deg / {100 * shift:.0f} cm apart score "
                    f"within {100 * (1 - ratio):.0f} % and nothing seen contradicts either"
                )
            else:
                rivals = sorted(set(other) - set(chosen))
                reason = (
                    f"ambiguous: placing camera(s) {rivals} instead scores within "
                    f"{100 * (1 - ratio):.0f} %, and the two cannot both hold"
                )
            out[c] = (ratio, reason)
    return out


def _support(agreement) -> float:
    """What a comparison says for a pose: its colour-matched points, less ``REFUTE`` for each
    point it contradicts (a point in free space is evidence against, as strong as several
    matches are for: a rival pose just under the contradiction bound loses to one that
    contradicts nothing)."""
    return agreement.color_matched - REFUTE * agreement.contradicting


def _score_on(search, state, cameras) -> float:
    """The support of the pairs of ``state`` that involve one of ``cameras``."""
    total = 0
    members = sorted(state)
    for a, c in enumerate(members):
        for q in members[a + 1 :]:
            if c in cameras or q in cameras:
                total += _support(search.pair(c, state[c], q, state[q]))
    return total


def _why_not(search, c, placed):
    """``(status, reason, scores)`` of a camera the chosen configuration does not place."""
    options = [search.against(c, i, placed) for i in search.options(c, placed)]
    config = search.config
    if not options:
        return "unconnected", "no pose found with any placed camera", None
    clear = [option for option in options if option[2] <= config.max_contradiction]
    if not clear:
        least = min(options, key=lambda option: (option[2], -option[1]))
        return (
            "contradicted",
            "every pose found contradicts a placed camera: the least puts "
            f"{100 * least[2]:.1f} % of the points that camera sees in its free space "
            f"(at most {100 * config.max_contradiction:.1f} % allowed)",
            _scores(*least, None),
        )
    best = max(clear, key=lambda option: option[1])
    if best[1] >= config.min_overlap:  # valid now, but beyond what the search kept
        return (
            "unconnected",
            f"not reached: a pose overlapping {100 * best[1]:.1f} % fits the placed cameras, "
            f"but no configuration the search kept ({BEAM} per size) led to it",
            _scores(*best, None),
        )
    return (
        "unconnected",
        "no pose that nothing contradicts overlaps a placed camera enough: the best matches "
        f"{100 * best[1]:.1f} % of the points (at least {100 * config.min_overlap:.1f} % needed)",
        _scores(*best, None),
    )


def _scores(agreement, pair_overlap, worst, ratio) -> dict:
    return {
        "overlap": agreement.overlap,
        "pair_overlap": pair_overlap,
        "contradiction": worst,
        "colour": agreement.colour,
        "runner_up": ratio,
    }


def _difference(a, b):
    cosine = np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cosine))), float(np.linalg.norm(a[:3, 3] - b[:3, 3]))


def _same(a, b, bounds=SAME_POSE) -> bool:
    angle, shift = _difference(a, b)
    return angle <= bounds[0] and shift <= bounds[1]
