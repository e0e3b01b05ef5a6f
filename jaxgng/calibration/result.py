"""The merged output of multi-camera map building: the result type and the merge."""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgng._util.geometry import move, voxel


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
        alone, so measure that with ``experiments/bench/bench_scale.py``), ``workers``, ``pool``,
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
      cameras: per camera what a user needs to trust its pose, a dict: ``camera``, ``placed``,
        ``overlap`` (the fraction of its ``fine_voxel`` cloud with a neighbour in another placed
        camera within the joint refinement's finest distance), ``residual_m`` (the RMS
        point-to-plane distance of those matches), ``agreeing`` (the other cameras whose pairwise
        registration agrees with the final relative pose) and ``cycle_confirmed`` (a cycle of
        cameras confirms the pose: it was placed through a confirmed cycle, or two other cameras
        agree with it; the reference always).
      cycle_poses: the poses chosen by the cycle check before the joint refinement
        (``refine="joint"``), else None.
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
    cameras: list = dataclasses.field(default_factory=list)
    cycle_poses: list | None = None
    placement_poses: list | None = None

    def summary(self) -> dict:
        """A JSON-ready dict: poses, connectivity, reference, groups, timings, merges."""
        return {
            "cameras": len(self.poses),
            "reference": int(self.reference),
            "connected": [bool(c) for c in self.connected],
            "poses": [None if p is None else np.asarray(p).tolist() for p in self.poses],
            "greedy_poses": None
            if self.greedy_poses is None
            else [None if p is None else np.asarray(p).tolist() for p in self.greedy_poses],
            "groups": [list(map(int, g)) for g in self.groups],
            "refine": self.refine,
            "seconds": dict(self.seconds),
            "registration": dict(self.registration),
            "merges": self.merges,
            "camera_report": self.cameras,
            "merged_nodes": int(len(self.merged_nodes)),
            "merged_edges": int(len(self.merged_edges)),
            "merged_points": int(len(self.merged_cloud)),
        }


def merge_outputs(dense, maps, poses, voxel_size):
    clouds, nodes, edges, owner = [], [], [], []
    offset = 0
    for c, pose in enumerate(poses):
        if pose is None:
            continue
        clouds.append(move(dense[c], pose))
        map_nodes, map_edges = maps[c]
        nodes.append(move(map_nodes, pose))
        edges.append(np.asarray(map_edges, np.int32).reshape(-1, 2) + offset)
        owner.append(np.full(len(map_nodes), c, np.int32))
        offset += len(map_nodes)
    cloud = voxel(np.concatenate(clouds), voxel_size)
    return cloud, np.concatenate(nodes), np.concatenate(edges), np.concatenate(owner)
