"""Multi-camera 3D environmental map building (section 4.2, Fig. 11), and a pose-graph option.

The paper's greedy strategy: fit one topological map per camera; register every map against
every other; merge each map with its best match (highest RANSAC fitness); keep one of identical
merges; fine-tune with Colored ICP; repeat on the enlarged maps until all maps are connected.

Beyond the paper, ``refine="posegraph"`` runs Open3D's pose-graph global optimisation over every
accepted pairwise registration of two cameras, in both directions (the greedy poses as the start,
the greedy merges as trusted edges, the other registrations prunable), which uses all the overlap
rather than one best match per round.

Cameras no successful registration reaches are reported with ``pose=None`` and
``connected=False``: a camera is never placed at a guessed pose. Poses are given in the frame of
a reference camera: camera 0, any chosen camera, or (``reference="largest"``) the lowest camera of
the largest connected group.

The pairwise registrations of a round run concurrently (``workers``, a thread or process pool).
Each pair's seed comes from the pair's identity (``pair_seed``), and results are collected in a
fixed pair order, so the maps, poses and tables do not depend on the worker count or on which
pair finishes first (docs/scale.md, "Registration at scale").
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import pickle
import time
from collections.abc import Callable

import jax
import numpy as np

from jaxgng.config import GNGConfig
from jaxgng.fitting import fit_batch, pad_clouds, prepare_points
from jaxgng.state import export_graph, select

REFINES = ("greedy", "posegraph")
REPRESENTATIONS = ("gng", "voxel")
METHODS = ("ransac", "open3d_ransac", "fgr")
POOLS = ("thread", "process")
Progress = Callable[[dict], None]


@dataclasses.dataclass(frozen=True)
class MultiViewResult:
    """A merged multi-camera map.

    Attributes:
      poses: one f64[4, 4] per camera, mapping that camera's points into the reference
        camera's frame (``X_ref = pose @ X_c``), or None for a camera that could not be
        connected to the reference camera.
      connected: bool per camera: whether it has a pose.
      reference: the index of the reference camera (its pose is the identity).
      merged_cloud: f32[N, 6 | 3] every connected camera's cloud in the reference frame,
        voxel-averaged at ``voxel_size``.
      merged_nodes: f32[m, F] the connected cameras' map nodes in the reference frame.
      merged_edges: i32[k, 2] their edges, indices into ``merged_nodes`` (the maps side by side).
      node_camera: i32[m] the camera each merged node came from.
      seconds: wall time per stage (``downsample``, ``fit``, ``register``, ``icp``,
        ``posegraph``, ``merge``) and ``total``; ``register`` is the registration stage's wall
        time, all rounds, with its pairs run concurrently.
      registration: the cost of the pairwise registrations: ``pairs`` (registrations run;
        cached pairs are not run again), ``pair_seconds`` (their per-pair seconds summed),
        ``seconds_per_pair`` (the mean), ``wall_seconds`` (the stage's wall time),
        ``start_seconds`` (of it, a process pool's start-up: spawning, imports),
        ``concurrency`` (``pair_seconds / wall_seconds``: how many pairs were in flight on
        average; the speed-up over ``workers=1`` only if a pair runs as fast alongside others as
        alone, so measure that with ``experiments/bench_scale.py``), ``workers``, ``pool``,
        ``rounds`` (registrations per round).
      pairs: the pairwise registration table, one dict per registration tried (``round``,
        ``source`` and ``target`` as lists of cameras, ``fitness``, ``inlier_rmse``, ``success``,
        ``accepted``, ``transform`` as nested lists, ``seconds``).
      merges: one list per round of the merges made: dicts (``source``, ``target`` camera
        lists, ``fitness``, ``icp_fitness``).
      groups: the camera groups at the end (the reference camera's first, then by lowest
        camera); more than one when some cameras could not be connected.
      greedy_poses: the greedy strategy's poses (equal to ``poses`` for ``refine="greedy"``),
        so that one run compares both.
      refine: ``"greedy"`` or ``"posegraph"``.
      maps: the per-camera maps, ``(nodes f32[m_c, F], edges i32[k_c, 2])`` in each camera's
        own frame.
    """

    poses: list
    connected: list
    reference: int
    merged_cloud: np.ndarray
    merged_nodes: np.ndarray
    merged_edges: np.ndarray
    node_camera: np.ndarray
    seconds: dict
    registration: dict
    pairs: list
    merges: list
    groups: list
    greedy_poses: list
    refine: str
    maps: list

    def summary(self) -> dict:
        """A JSON-ready dict: poses, connectivity, reference, groups, timings, merges."""
        return {
            "cameras": len(self.poses),
            "reference": int(self.reference),
            "connected": [bool(c) for c in self.connected],
            "poses": [None if p is None else np.asarray(p).tolist() for p in self.poses],
            "greedy_poses": [
                None if p is None else np.asarray(p).tolist() for p in self.greedy_poses
            ],
            "groups": [list(map(int, g)) for g in self.groups],
            "refine": self.refine,
            "seconds": dict(self.seconds),
            "registration": dict(self.registration),
            "merges": self.merges,
            "merged_nodes": int(len(self.merged_nodes)),
            "merged_edges": int(len(self.merged_edges)),
            "merged_points": int(len(self.merged_cloud)),
        }


def build_map(
    clouds,
    *,
    seed: int = 0,
    config: GNGConfig | None = None,
    refine: str = "greedy",
    voxel_size: float = 0.01,
    representation: str = "gng",
    method: str = "ransac",
    icp: bool = True,
    max_rounds: int | None = None,
    min_colour_agreement: float = 0.0,
    fine_voxel: float = 0.02,
    final_icp: bool = False,
    progress: Progress | None = None,
    maps=None,
    register_fn=None,
    refine_fn=None,
    reference: int | str = 0,
    workers: int | None = None,
    pool: str = "thread",
) -> MultiViewResult:
    """Calibrate several cameras from their clouds and merge them into one map.

    Args:
      clouds: a list of C >= 1 arrays f32[D_i, 3 | 6] (xyz in metres, rgb in [0, 1]), each in its
        own camera's frame, in no particular order.
      seed: integer seed of the map fits and the registrations (each pair's seed is
        ``pair_seed(seed, source cameras, target cameras)``).
      config: the ``GNGConfig`` of the per-camera maps (default ``GNGConfig()``).
      refine: ``"greedy"`` (the paper's strategy) or ``"posegraph"`` (greedy, then a pose graph
        over the merges and every accepted single-camera registration, both directions, on
        the maps; the greedy poses stay in ``greedy_poses``).
      voxel_size: the voxel edge in metres the clouds are averaged at before fitting (the
        paper's 0.01) and the merged cloud is averaged at.
      representation: ``"gng"`` (the topological maps) or ``"voxel"`` (the voxel clouds
        themselves, the voxel-only baseline).
      method: the global registration: ``"ransac"``, ``"open3d_ransac"`` or ``"fgr"``.
      icp: fine-tune every merge with Colored ICP on the two merged maps.
      max_rounds: stop merging after this many rounds (default: C - 1, the most needed).
      min_colour_agreement: accept a registration only when at least this fraction of its
        geometric inliers also match in colour (``colour_fitness``); 0 (default) turns the
        check off. It rejects 180-degree flips in box-like rooms of distinctly coloured walls,
        but real views of the same surface often disagree in colour (docs/multiview.md).
      fine_voxel: the voxel edge (metres) of the clouds ``final_icp`` refines on; 0 uses the
        ``voxel_size`` clouds.
      final_icp: after everything, Colored ICP of every connected camera's ``fine_voxel`` cloud
        against all the others' (``refine_dense``), for greedy and pose-graph poses alike.
      progress: called with dicts (``stage``, ``done``, ``total``) while working.
      maps: skip the fits and use these per-camera maps, one ``(nodes f32[m_c, F], edges
        i32[k_c, 2])`` per cloud in its camera's frame (e.g. loaded with ``jaxgng.io.load_map``).
      register_fn: replaces the pairwise registration: ``f(source f32[n, F], target f32[m, F],
        seed) -> object`` with ``transform`` (source -> target), ``fitness``, ``inlier_rmse``,
        ``success``. Default: ``jaxgng.registration.register`` with ``method``. It is called
        from ``workers`` threads at once (``workers=1`` for one that is not thread-safe).
      refine_fn: replaces the Colored ICP fine-tune: ``f(source, target, init) -> object`` like
        ``register_fn``'s, or None to use the default.
      reference: the camera whose frame the poses are given in: a camera index (default 0), or
        ``"largest"``: the lowest camera of the largest connected group (ties: the group with
        the lowest camera), so that an isolated camera 0 does not leave the others unplaced.
      workers: pairwise registrations run at once (default: the CPU cores this process may use,
        at most C * (C - 1); 1 runs them one after the other). Results do not depend on it.
      pool: ``"thread"`` (default: no start-up cost, any ``register_fn``; Open3D's feature
        computation holds Python's lock, the rest overlaps) or ``"process"`` (spawned worker
        processes: a few seconds to start and import, then full parallelism; ``register_fn``
        must be picklable, e.g. a module-level function, and a script calling it needs the
        ``if __name__ == "__main__":`` guard).

    Returns:
      A ``MultiViewResult``.

    Raises:
      ValueError / TypeError: bad clouds or options, naming the fix.
    """
    start = time.perf_counter()
    cfg = config if config is not None else GNGConfig()
    if not isinstance(cfg, GNGConfig):
        raise TypeError(f"config must be a jaxgng.GNGConfig; got {type(cfg).__name__}")
    if refine not in REFINES:
        raise ValueError(f"refine must be one of {REFINES}; got {refine!r}")
    if representation not in REPRESENTATIONS:
        raise ValueError(f"representation must be one of {REPRESENTATIONS}; got {representation!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise TypeError(f"seed must be an int; got {type(seed).__name__}")
    if not (isinstance(voxel_size, (int, float)) and np.isfinite(voxel_size) and voxel_size >= 0):
        raise ValueError(f"voxel_size must be a number >= 0 (0: no averaging); got {voxel_size!r}")
    clouds = _check_clouds(clouds)
    n_cams = len(clouds)
    _check_reference(reference, n_cams)
    workers = _check_workers(workers, pool, n_cams)
    if pool == "process" and workers > 1 and register_fn is not None:
        _check_picklable(register_fn)  # before the fits, not after
    rounds = n_cams - 1 if max_rounds is None else int(max_rounds)
    seconds = {}

    tick = time.perf_counter()
    dense = [_voxel(cloud, voxel_size) for cloud in clouds]
    seconds["downsample"] = time.perf_counter() - tick

    tick = time.perf_counter()
    _report(progress, stage="fit", done=0, total=n_cams)
    if maps is not None:
        maps = _check_maps(maps, n_cams)
    elif representation == "gng":
        maps = _fit_maps(dense, clouds, cfg, seed)
    else:
        maps = [(cloud, np.zeros((0, 2), np.int32)) for cloud in dense]
    _report(progress, stage="fit", done=n_cams, total=n_cams)
    seconds["fit"] = time.perf_counter() - tick

    register_fn = register_fn or _DefaultRegister(method)
    refine_fn = refine_fn or _default_refine()
    merger = _GreedyMerger(
        [nodes for nodes, _ in maps],
        register_fn,
        refine_fn if icp else None,
        seed,
        progress,
        min_colour_agreement,
        workers=workers,
        pool=pool,
    )
    try:
        merger.run(rounds)
    finally:
        merger.close()
    seconds["register"] = merger.seconds_register
    seconds["icp"] = merger.seconds_icp
    ref = merger.reference_camera(reference)
    greedy = merger.poses_to(ref)

    poses = greedy
    if refine == "posegraph":
        tick = time.perf_counter()
        poses = optimise_pose_graph(greedy, merger.pose_graph_edges(), reference=ref)
        seconds["posegraph"] = time.perf_counter() - tick
    if final_icp and n_cams > 1:
        tick = time.perf_counter()
        fine = dense if not fine_voxel else [_voxel(cloud, fine_voxel) for cloud in dense]
        greedy = refine_dense(fine, greedy, reference=ref)
        poses = greedy if refine == "greedy" else refine_dense(fine, poses, reference=ref)
        seconds["final_icp"] = time.perf_counter() - tick

    tick = time.perf_counter()
    merged_cloud, merged_nodes, merged_edges, node_camera = _merge(dense, maps, poses, voxel_size)
    seconds["merge"] = time.perf_counter() - tick
    seconds["total"] = time.perf_counter() - start
    return MultiViewResult(
        poses=poses,
        connected=[p is not None for p in poses],
        reference=ref,
        merged_cloud=merged_cloud,
        merged_nodes=merged_nodes,
        merged_edges=merged_edges,
        node_camera=node_camera,
        seconds=seconds,
        registration=merger.registration_cost(),
        pairs=merger.table,
        merges=merger.merges,
        groups=merger.final_groups(ref),
        greedy_poses=greedy,
        refine=refine,
        maps=maps,
    )


# --- the greedy strategy (Fig. 11) ----------------------------------------------------------


@dataclasses.dataclass
class _Group:
    """Cameras merged so far: their poses in the anchor camera's frame and the merged map."""

    anchor: int
    members: dict  # camera -> f64[4, 4] camera -> anchor
    nodes: np.ndarray  # f32[n, F] in the anchor's frame

    @property
    def key(self) -> frozenset:
        return frozenset(self.members)


class _GreedyMerger:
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
    ):
        self.register_fn, self.refine_fn = register_fn, refine_fn
        self.min_agreement = float(min_agreement)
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
            )
            for source, target in jobs
        ]
        total = len(tasks)
        if self.workers == 1 or total < 2:
            outcomes = []
            for done, task in enumerate(tasks, start=1):
                outcomes.append(_register_pair(*task))
                _report(self.progress, stage="register", done=done, total=total)
        else:
            executor = self._executor(total)
            futures = [executor.submit(_register_pair, *task) for task in tasks]
            for done, _ in enumerate(concurrent.futures.as_completed(futures), start=1):
                _report(self.progress, stage="register", done=done, total=total)
            outcomes = [future.result() for future in futures]  # the fixed order
        for (source, target), outcome in zip(jobs, outcomes):
            accepted = (
                outcome["success"]
                and outcome["finite"]
                and outcome["colour_agreement"] >= self.min_agreement
            )
            transform = np.asarray(outcome["transform"], np.float64)
            self.table.append(
                {
                    "round": round_index,
                    "source": sorted(source.members),
                    "target": sorted(target.members),
                    "seed": outcome["seed"],
                    "fitness": outcome["fitness"],
                    "colour_fitness": outcome["colour_fitness"],
                    "colour_agreement": outcome["colour_agreement"],
                    "inlier_rmse": outcome["inlier_rmse"],
                    "success": outcome["success"],
                    "accepted": accepted,
                    "transform": transform.tolist(),
                    "seconds": outcome["seconds"],
                }
            )
            self.cache[(source.key, target.key)] = (
                accepted,
                outcome["colour_fitness"],
                transform,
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
            from jaxgng.registration import open3d_threads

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
            best: dict[int, tuple[float, int, np.ndarray]] = {}
            for g, h in ordered:
                accepted, fitness, transform = self.cache[(self.groups[g].key, self.groups[h].key)]
                if accepted and (g not in best or fitness > best[g][0]):
                    best[g] = (fitness, h, transform)
            if not best:
                return  # nothing overlaps any more: the remaining groups stay apart
            # unordered picks: a mutual pick is one merge, kept with the higher fitness
            picks: dict[frozenset, tuple[float, int, int, np.ndarray]] = {}
            for g, (fitness, h, transform) in best.items():
                pair = frozenset((g, h))
                if pair not in picks or fitness > picks[pair][0]:
                    picks[pair] = (fitness, g, h, transform)
            self._merge_round(round_index, list(picks.values()))

    def _merge_round(self, round_index, picks):
        n = len(self.groups)
        parent = list(range(n))

        def root(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for _, g, h, _ in picks:
            parent[root(g)] = root(h)
        # refine each pick (source group -> target group, anchor frames) with Colored ICP
        links: dict[int, list[tuple[int, np.ndarray]]] = {i: [] for i in range(n)}
        made = []
        for fitness, g, h, transform in sorted(picks, key=lambda p: -p[0]):
            icp_fitness = None
            if self.refine_fn is not None:
                tick = time.perf_counter()
                refined = self.refine_fn(self.groups[g].nodes, self.groups[h].nodes, transform)
                self.seconds_icp += time.perf_counter() - tick
                candidate = np.asarray(refined.transform, np.float64)
                # keep the refinement only when it does not lose overlap (ICP can slide off)
                if np.all(np.isfinite(candidate)):
                    distance = getattr(refined, "eval_distance", None) or _spacing(
                        self.groups[h].nodes[:, :3]
                    )
                    score, _ = colour_fitness(
                        self.groups[g].nodes, self.groups[h].nodes, candidate, distance
                    )
                    if score >= 0.95 * fitness:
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
                nodes.append(_transform(self.groups[i].nodes, to_head[i]))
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
        for (source_key, target_key), (accepted, _, transform) in self.cache.items():
            if accepted and len(source_key) == 1 and len(target_key) == 1:
                (s,), (t,) = tuple(source_key), tuple(target_key)
                if frozenset((s, t)) not in merged:
                    edges.append((s, t, transform, False))
        maps = self.camera_maps
        return [(s, t, T, trusted, maps[s], maps[t]) for s, t, T, trusted in edges]


def colour_fitness(source, target, transform, distance: float, *, tolerance: float = 0.1):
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
    moved = _transform(source[:, :3], transform)
    nearest, index = cKDTree(target[:, :3]).query(moved, k=1)
    inlier = nearest < distance
    if source.shape[1] < 6 or target.shape[1] < 6:
        return float(inlier.mean()), 1.0
    same = np.linalg.norm(source[:, 3:6] - target[index, 3:6], axis=1) < tolerance
    matched = inlier & same
    agreement = float(matched.sum() / inlier.sum()) if inlier.any() else 1.0
    return float(matched.mean()), agreement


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
    from jaxgng.registration import evaluate, refine_colored_icp

    poses = [None if p is None else np.asarray(p, np.float64) for p in poses]
    placed = [c for c, p in enumerate(poses) if p is not None]
    if len(placed) < 2 or poses[reference] is None:
        return poses
    spacing = max(_spacing(np.asarray(clouds[c])[:, :3]) for c in placed)
    distance = distance_factor * spacing
    for _ in range(sweeps):
        for c in placed:
            if c == reference:
                continue
            others = np.concatenate([_transform(clouds[o], poses[o]) for o in placed if o != c])
            before, _, _ = evaluate(clouds[c], others, poses[c], distance)
            refined = refine_colored_icp(
                clouds[c], others, poses[c], distance=distance, scales=(2.0, 1.0)
            )
            if np.all(np.isfinite(refined.transform)) and refined.fitness >= before:
                poses[c] = np.asarray(refined.transform, np.float64)
    return poses


# --- pose graph -----------------------------------------------------------------------------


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
    from jaxgng.registration import open3d_threads

    with open3d_threads(threads):
        return _optimise_pose_graph(poses, edges, reference, edge_prune_threshold)


def _optimise_pose_graph(poses, edges, reference, edge_prune_threshold):
    from jaxgng._open3d import open3d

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
        spacing = _spacing(np.asarray(target_points)[:, :3])
        distances.append(spacing)
        # Open3D's edge residual is a perturbation in the source frame (inv(T) inv(P_t) P_s),
        # but its information helper sums over target points in the target frame; with the
        # roles swapped (target moved by inv(T) onto the source) it sums over source points,
        # the frame the residual lives in. The two agree only when T is near the identity.
        information = reg.get_information_matrix_from_point_clouds(
            target,
            source,
            1.5 * spacing,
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


# --- helpers --------------------------------------------------------------------------------


def _check_clouds(clouds):
    if isinstance(clouds, np.ndarray) or not isinstance(clouds, (list, tuple)):
        raise TypeError(
            "clouds must be a list of [D_i, 3 | 6] arrays, one per camera; got "
            f"{type(clouds).__name__}"
        )
    if len(clouds) == 0:
        raise ValueError("clouds is empty: give one [D_i, 3 | 6] array per camera")
    checked = []
    for c, cloud in enumerate(clouds):
        cloud = prepare_points(cloud, GNGConfig(n_starts=1, n_phases=1), name=f"clouds[{c}]")
        checked.append(cloud)
    widths = {cloud.shape[1] for cloud in checked}
    if len(widths) != 1:
        raise ValueError(
            "clouds must all be xyz [D, 3] or all xyz + rgb [D, 6]; got widths "
            f"{[cloud.shape[1] for cloud in checked]}"
        )
    return checked


def _check_maps(maps, n_cams):
    if not isinstance(maps, (list, tuple)) or len(maps) != n_cams:
        raise ValueError(f"maps must be a list of {n_cams} (nodes, edges) pairs, one per cloud")
    checked = []
    for c, item in enumerate(maps):
        if not isinstance(item, (list, tuple)) or len(item) != 2:
            raise ValueError(f"maps[{c}] must be a (nodes, edges) pair")
        nodes = np.asarray(item[0], np.float32)
        edges = np.asarray(item[1]).reshape(-1, 2).astype(np.int32)
        if nodes.ndim != 2 or nodes.shape[1] not in (3, 6) or len(nodes) < 3:
            raise ValueError(f"maps[{c}] nodes must be [m >= 3, 3 | 6]; got {nodes.shape}")
        if len(edges) and (edges.min() < 0 or edges.max() >= len(nodes)):
            raise ValueError(f"maps[{c}] edges index nodes outside 0..{len(nodes) - 1}")
        checked.append((nodes, edges))
    return checked


def _voxel(cloud, voxel_size):
    if voxel_size == 0:
        return cloud
    from jaxgng.baselines.downsample import voxel_downsample

    down = voxel_downsample(cloud, voxel_size)
    if cloud.shape[1] == 6:  # a mean of colours in [0, 1] can round a hair past 1
        down[:, 3:] = np.clip(down[:, 3:], 0.0, 1.0)
    return down


def _fit_maps(dense, raw, cfg, seed):
    """One map per camera with ``fit_batch`` (one compiled program for all cameras)."""
    clouds = []
    for c, (small, full) in enumerate(zip(dense, raw)):
        # a cloud the voxel grid thinned below the fit's minimum falls back to its raw points
        cloud = small if len(small) >= cfg.min_points else full
        clouds.append(prepare_points(cloud, cfg, name=f"clouds[{c}]"))
    # fit_batch pads to a size bucket, so runs with similar cloud sizes share one program
    padded, valid = pad_clouds(clouds)
    keys = jax.random.split(jax.random.key(int(seed)), len(clouds))
    state = fit_batch(padded, valid, keys=keys, config=cfg)
    return [export_graph(select(state, c)) for c in range(len(clouds))]


@dataclasses.dataclass(frozen=True)
class _DefaultRegister:
    """``jaxgng.registration.register`` with ``method``: a class, so worker processes can unpickle
    it."""

    method: str

    def __call__(self, source, target, seed):
        from jaxgng.registration import register

        return register(source, target, seed=int(seed), method=self.method)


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
    from jaxgng._open3d import open3d

    open3d()


def _register_pair(register_fn, source_nodes, target_nodes, seed) -> dict:
    """One registration and its colour check; module-level so that process pools can run it."""
    tick = time.perf_counter()
    result = register_fn(source_nodes, target_nodes, seed)
    took = time.perf_counter() - tick
    transform = np.asarray(result.transform, np.float64)
    finite = bool(np.all(np.isfinite(transform)))
    score, agreement = float(result.fitness), 1.0
    if finite:
        distance = getattr(result, "eval_distance", None) or _spacing(target_nodes[:, :3])
        score, agreement = colour_fitness(source_nodes, target_nodes, transform, distance)
    return {
        "seed": int(seed),
        "transform": transform,
        "finite": finite,
        "fitness": float(result.fitness),
        "colour_fitness": score,
        "colour_agreement": agreement,
        "inlier_rmse": float(result.inlier_rmse),
        "success": bool(result.success),
        "seconds": took,
    }


def _check_reference(reference, n_cams) -> None:
    if isinstance(reference, str):
        if reference != "largest":
            raise ValueError(f'reference must be a camera index or "largest"; got {reference!r}')
        return
    if not isinstance(reference, (int, np.integer)) or isinstance(reference, bool):
        raise TypeError(
            f'reference must be a camera index (int) or "largest"; got {type(reference).__name__}'
        )
    if not 0 <= reference < n_cams:
        raise ValueError(
            f"reference must be a camera index in 0..{n_cams - 1} for {n_cams} clouds; "
            f"got {reference}"
        )


def _check_workers(workers, pool, n_cams) -> int:
    if pool not in POOLS:
        raise ValueError(f"pool must be one of {POOLS}; got {pool!r}")
    if workers is None:
        return max(1, min(_cpu_count(), n_cams * (n_cams - 1)))
    if not isinstance(workers, (int, np.integer)) or isinstance(workers, bool):
        raise TypeError(
            f"workers must be a positive int (1: one pair at a time) or None; got "
            f"{type(workers).__name__}"
        )
    if workers < 1:
        raise ValueError(f"workers must be >= 1 (1: one pair at a time); got {workers}")
    return int(workers)


def _cpu_count() -> int:
    """The cores this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def _check_picklable(register_fn) -> None:
    try:
        pickle.dumps(register_fn)
    except Exception as error:  # pickle raises several types (PicklingError, AttributeError)
        raise TypeError(
            'pool="process" sends register_fn to worker processes, but it cannot be pickled '
            f'({error}); use a module-level function, or pool="thread"'
        ) from None


def _default_refine():
    from jaxgng.registration import node_spacing, refine_colored_icp

    def refine(source, target, init):
        spacing = max(node_spacing(source), node_spacing(target))
        return refine_colored_icp(source, target, init, distance=spacing, scales=(2.0, 1.0))

    return refine


def _transform(points, transform):
    points = np.asarray(points)
    out = points.astype(np.float32).copy()
    rotation, translation = transform[:3, :3], transform[:3, 3]
    out[:, :3] = (points[:, :3].astype(np.float64) @ rotation.T + translation).astype(np.float32)
    return out


def _spacing(xyz):
    from scipy.spatial import cKDTree

    distances, _ = cKDTree(xyz).query(xyz, k=2)
    return float(np.median(distances[:, 1]))


def _merge(dense, maps, poses, voxel_size):
    clouds, nodes, edges, owner = [], [], [], []
    offset = 0
    for c, pose in enumerate(poses):
        if pose is None:
            continue
        clouds.append(_transform(dense[c], pose))
        map_nodes, map_edges = maps[c]
        nodes.append(_transform(map_nodes, pose))
        edges.append(np.asarray(map_edges, np.int32).reshape(-1, 2) + offset)
        owner.append(np.full(len(map_nodes), c, np.int32))
        offset += len(map_nodes)
    cloud = _voxel(np.concatenate(clouds), voxel_size)
    return cloud, np.concatenate(nodes), np.concatenate(edges), np.concatenate(owner)


def _report(progress, **event):
    if progress is not None:
        progress(event)
