"""The paper's greedy merging strategy (section 4.2, Fig. 11).

Fit one topological map per camera; register every map against every other; merge each map with
its best match; keep one of identical merges; fine-tune with Colored ICP; repeat on the enlarged
maps until all maps are connected. The registrations run through ``jaxgng.calibration.pairs``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import time

import numpy as np

from jaxgng._util.geometry import move, spacing
from jaxgng._util.progress import report
from jaxgng.calibration.pairs import _register_pair, _start_worker, color_fitness, pair_seed
from jaxgng.registration import open3d_threads

SCORES = ("color_fitness", "fitness", "ransac_fitness")


@dataclasses.dataclass
class _Group:
    """Cameras merged so far: their poses in the anchor camera's frame and the merged map."""

    anchor: int
    members: dict  # camera -> f64[4, 4] camera -> anchor
    nodes: np.ndarray  # f32[n, F] in the anchor's frame

    @property
    def key(self) -> frozenset:
        return frozenset(self.members)


class GreedyMerger:
    """The bookkeeping of Fig. 11: which group merges with which, round after round.

    Every group is registered against every other (both directions: RANSAC fitness is not
    symmetric); each group picks its accepted match of highest fitness; the picks are unordered
    pairs, so a mutual pick (a -> b and b -> a) is one merge; picks that chain (a -> b, b -> c)
    join into one group. Pair results between groups that did not change are reused.
    """

    def __init__(
        self,
        maps,
        register_fn,
        refine_fn,
        seed,
        progress,
        min_agreement,
        *,
        workers: int = 1,
        pool: str = "thread",
        score: str = "color_fitness",
        hypotheses: int = 1,
    ):
        if score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}; got {score!r}")
        self.register_fn, self.refine_fn = register_fn, refine_fn
        self.min_agreement = float(min_agreement)
        self.score = score
        self.hypotheses = int(hypotheses)
        self.seed, self.progress = int(seed), progress
        self.workers, self.pool = int(workers), pool
        self.camera_maps = [np.asarray(m, np.float32) for m in maps]
        self.groups = [
            _Group(anchor=c, members={c: np.eye(4)}, nodes=m)
            for c, m in enumerate(self.camera_maps)
        ]
        self.table: list[dict] = []
        self.merges: list[list[dict]] = []
        self.cache: dict = {}
        self.trusted: list[tuple[int, int, np.ndarray]] = []  # merge edges, camera level
        self.seconds_register = 0.0  # wall time of the registration stage
        self.seconds_icp = 0.0
        self.pairs_per_round: list[int] = []
        self.seconds_start = 0.0  # a process pool's start-up

    def _register_round(self, jobs: list, round_index: int) -> None:
        """Register the round's new (source group, target group) pairs, concurrently.

        Results go into the cache and the table in the order of ``jobs`` (the fixed pair
        order), whatever order the pool finishes them in.
        """
        tick = time.perf_counter()
        tasks = [
            (
                self.register_fn,
                source.nodes,
                target.nodes,
                pair_seed(self.seed, source.members, target.members),
                # further hypotheses for the cycle check: pairs of single cameras only
                self.hypotheses if len(source.members) == len(target.members) == 1 else 1,
            )
            for source, target in jobs
        ]
        total = len(tasks)
        if self.workers == 1 or total < 2:
            outcomes = []
            for done, task in enumerate(tasks, start=1):
                outcomes.append(_register_pair(*task))
                report(self.progress, stage="register", done=done, total=total)
        else:
            executor = self._executor(total)
            futures = [executor.submit(_register_pair, *task) for task in tasks]
            for done, _ in enumerate(concurrent.futures.as_completed(futures), start=1):
                report(self.progress, stage="register", done=done, total=total)
            outcomes = [future.result() for future in futures]  # the fixed order
        for (source, target), outcome in zip(jobs, outcomes):
            accepted = (
                outcome["success"]
                and outcome["finite"]
                and outcome["color_agreement"] >= self.min_agreement
            )
            transform = np.asarray(outcome["transform"], np.float64)
            self.table.append(
                {
                    "round": round_index,
                    "source": sorted(source.members),
                    "target": sorted(target.members),
                    "seed": outcome["seed"],
                    "fitness": outcome["fitness"],
                    "color_fitness": outcome["color_fitness"],
                    "color_agreement": outcome["color_agreement"],
                    "ransac_fitness": outcome["ransac_fitness"],
                    "inlier_rmse": outcome["inlier_rmse"],
                    "success": outcome["success"],
                    "accepted": accepted,
                    "transform": transform.tolist(),
                    "seconds": outcome["seconds"],
                    "alternatives": outcome["alternatives"],
                }
            )
            self.cache[(source.key, target.key)] = (
                accepted,
                outcome[self.score],
                transform,
                outcome["color_fitness"],
            )
        self.pairs_per_round.append(total)
        self.seconds_register += time.perf_counter() - tick

    def _executor(self, round_pairs: int):
        """The pool, started on first use and kept for later rounds (closed by ``close``)."""
        if getattr(self, "_pool", None) is None:
            size = min(self.workers, round_pairs)
            if self.pool == "thread":
                self._pool = concurrent.futures.ThreadPoolExecutor(size)
            else:
                # spawn, not fork: forking a process that runs JAX's threads can deadlock
                tick = time.perf_counter()
                self._pool = concurrent.futures.ProcessPoolExecutor(
                    size,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_start_worker,
                )
                # wait for the workers (imports included), so that the pairs' seconds are the
                # registrations' own and the start-up is reported apart
                concurrent.futures.wait([self._pool.submit(_start_worker) for _ in range(size)])
                self.seconds_start = time.perf_counter() - tick
        return self._pool

    def close(self) -> None:
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def registration_cost(self) -> dict:
        pair_seconds = float(sum(row["seconds"] for row in self.table))
        count = len(self.table)
        wall = float(self.seconds_register)
        return {
            "pairs": count,
            "pair_seconds": pair_seconds,
            "seconds_per_pair": pair_seconds / count if count else 0.0,
            "wall_seconds": wall,
            "start_seconds": float(self.seconds_start),
            "concurrency": pair_seconds / wall if wall > 0 else 1.0,
            "workers": self.workers,
            "pool": self.pool,
            "rounds": list(self.pairs_per_round),
        }

    def run(self, rounds: int):
        if self.pool == "thread" and self.workers > 1:
            # Open3D's thread limit is process-wide and each registration sets and restores it
            # (``open3d_threads``): interleaved restores from concurrent pairs would let a pair
            # run multi-threaded (last-bit differences) and leave the limit changed. Holding it
            # at 1 for the whole stage makes every nested set/restore a no-op.

            with open3d_threads(1):
                self._run(rounds)
        else:
            self._run(rounds)

    def _run(self, rounds: int):
        for round_index in range(1, rounds + 1):
            if len(self.groups) == 1:
                return
            ordered = [
                (g, h) for g in range(len(self.groups)) for h in range(len(self.groups)) if g != h
            ]
            jobs, queued = [], set()
            for g, h in ordered:
                key = (self.groups[g].key, self.groups[h].key)
                if key not in self.cache and key not in queued:
                    queued.add(key)
                    jobs.append((self.groups[g], self.groups[h]))
            self._register_round(jobs, round_index)
            best: dict[int, tuple] = {}
            for g, h in ordered:
                accepted, rank, transform, colour = self.cache[
                    (self.groups[g].key, self.groups[h].key)
                ]
                if accepted and (g not in best or rank > best[g][0]):
                    best[g] = (rank, h, transform, colour)
            if not best:
                return  # nothing overlaps any more: the remaining groups stay apart
            # unordered picks: a mutual pick is one merge, kept with the higher score
            picks: dict[frozenset, tuple] = {}
            for g, (rank, h, transform, colour) in best.items():
                pair = frozenset((g, h))
                if pair not in picks or rank > picks[pair][0]:
                    picks[pair] = (rank, g, h, transform, colour)
            self._merge_round(round_index, list(picks.values()))

    def _merge_round(self, round_index, picks):
        n = len(self.groups)
        parent = list(range(n))

        def root(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for _, g, h, _, _ in picks:
            parent[root(g)] = root(h)
        # refine each pick (source group -> target group, anchor frames) with Colored ICP
        links: dict[int, list[tuple[int, np.ndarray]]] = {i: [] for i in range(n)}
        made = []
        for fitness, g, h, transform, colour in sorted(picks, key=lambda p: -p[0]):
            icp_fitness = None
            if self.refine_fn is not None:
                tick = time.perf_counter()
                refined = self.refine_fn(self.groups[g].nodes, self.groups[h].nodes, transform)
                self.seconds_icp += time.perf_counter() - tick
                candidate = np.asarray(refined.transform, np.float64)
                # keep the refinement only when it does not lose overlap (ICP can slide off)
                if np.all(np.isfinite(candidate)):
                    distance = getattr(refined, "eval_distance", None) or spacing(
                        self.groups[h].nodes[:, :3]
                    )
                    score, _ = color_fitness(
                        self.groups[g].nodes, self.groups[h].nodes, candidate, distance
                    )
                    if score >= 0.95 * colour:
                        transform = candidate
                        icp_fitness = score
            links[g].append((h, np.linalg.inv(transform)))  # h's anchor -> g's anchor
            links[h].append((g, transform))  # g's anchor -> h's anchor
            self.trusted.append((self.groups[g].anchor, self.groups[h].anchor, transform))
            made.append(
                {
                    "source": sorted(self.groups[g].members),
                    "target": sorted(self.groups[h].members),
                    "fitness": float(fitness),
                    "icp_fitness": icp_fitness,
                }
            )
        self.merges.append(made)
        new_groups = []
        for component in sorted({root(i) for i in range(n)}):
            members = [i for i in range(n) if root(i) == component]
            if len(members) == 1:
                new_groups.append(self.groups[members[0]])
                continue
            # the new anchor: the group holding the lowest camera (camera 0 stays the anchor)
            head = min(members, key=lambda i: min(self.groups[i].members))
            to_head = {head: np.eye(4)}  # group anchor -> head anchor
            stack = [head]
            while stack:  # the picks of one component form a tree: walk it from the head
                i = stack.pop()
                for j, j_to_i in links[i]:
                    if j not in to_head:
                        to_head[j] = to_head[i] @ j_to_i
                        stack.append(j)
            cameras, nodes = {}, []
            for i in members:
                for cam, cam_to_anchor in self.groups[i].members.items():
                    cameras[cam] = to_head[i] @ cam_to_anchor
                nodes.append(move(self.groups[i].nodes, to_head[i]))
            merged = _Group(
                anchor=self.groups[head].anchor,
                members=dict(sorted(cameras.items())),
                nodes=np.concatenate(nodes).astype(np.float32),
            )
            new_groups.append(merged)
        new_groups.sort(key=lambda group: min(group.members))
        self.groups = new_groups

    def reference_camera(self, reference) -> int:
        """The reference camera: ``reference`` itself, or the lowest camera of the largest group."""
        if reference != "largest":
            return int(reference)
        largest = max(self.groups, key=lambda group: (len(group.members), -min(group.members)))
        return min(largest.members)

    def poses_to(self, reference: int) -> list:
        """Per camera the f64[4, 4] camera -> reference pose, None outside the reference's group."""
        n_cams = len(self.camera_maps)
        poses: list = [None] * n_cams
        for group in self.groups:
            if reference in group.members:
                to_reference = np.linalg.inv(group.members[reference])
                for cam, cam_to_anchor in group.members.items():
                    poses[cam] = to_reference @ cam_to_anchor
                poses[reference] = np.eye(4)
        return poses

    def final_groups(self, reference: int = 0) -> list:
        groups = [sorted(group.members) for group in self.groups]
        return sorted(groups, key=lambda members: (reference not in members, members[0]))

    def pose_graph_edges(self) -> list:
        """Camera-level constraints ``(source, target, T, trusted, source_nodes, target_nodes)``.

        The merges (anchor to anchor, after ICP) are trusted. Every other accepted registration
        between two single cameras (round 1) is a prunable constraint, in both directions:
        RANSAC is not symmetric, so the two are separate estimates. A registration of a camera
        pair that a merge joined directly is left out: the merge is the same estimate after its
        ICP, and counting both would weigh the unrefined one twice. The constraints keep the
        transforms that the registrations and merges produced on the maps; they are not
        fine-tuned again on denser clouds (that pulled poses into flat ICP basins on 7-Scenes,
        docs/multiview.md). The nodes set each constraint's information matrix.
        """
        edges = [(s, t, T, True) for s, t, T in self.trusted]
        merged = {frozenset((s, t)) for s, t, _ in self.trusted}
        for (source_key, target_key), (accepted, _, transform, _) in self.cache.items():
            if accepted and len(source_key) == 1 and len(target_key) == 1:
                (s,), (t,) = tuple(source_key), tuple(target_key)
                if frozenset((s, t)) not in merged:
                    edges.append((s, t, transform, False))
        maps = self.camera_maps
        return [(s, t, T, trusted, maps[s], maps[t]) for s, t, T, trusted in edges]
