"""Multi-camera 3D environmental map building (section 4.2, Fig. 11): ``build_map``.

``build_map(clouds, seed=0)`` fits one map per camera, registers the maps pairwise and places
the cameras by one of five strategies (``MapOptions.refine``):

* ``"verified"`` (default): pose candidates per pair (``jaxgng.calibration.candidates``), each
  checked densely against free space and back faces (``jaxgng.calibration.visibility``), the
  cameras placed by a search over configurations that leaves a camera unplaced when two of its
  poses explain the data alike (``jaxgng.calibration.placement``), then the joint refinement;
* ``"greedy"``: the paper's greedy merging (``jaxgng.calibration.greedy``);
* ``"posegraph"``: greedy, then Open3D's pose graph over every accepted registration
  (``jaxgng.calibration.posegraph``);
* ``"cycles"``: the cameras placed through the pairwise hypotheses that camera cycles confirm
  (``jaxgng.calibration.cycles``: a flip that wins a pair loses the cycle), then a pose graph over
  the registrations those poses agree with;
* ``"joint"``: the cycle-checked poses, then all refined at once on the dense clouds
  (``jaxgng.calibration.joint``).

Cameras that cannot be placed reliably are reported with ``pose=None`` and ``connected=False``:
a camera is never placed at a guessed pose. ``MultiViewResult.cameras`` says per camera how far to
trust its pose: its overlap with the others, its residual, and whether a cycle confirms it.
Options live in the frozen ``MapOptions`` (``jaxgng.calibration.options``: presets for the paper
and the baselines of Table 7); the result type and the merged output are in
``jaxgng.calibration.result``.
"""

from __future__ import annotations

import concurrent.futures
import os
import pickle
import time
import warnings
from collections.abc import Callable

import jax
import numpy as np

from jaxgng._util.checks import check_points
from jaxgng._util.geometry import spacing, voxel
from jaxgng._util.progress import report
from jaxgng.calibration.candidates import pair_candidates
from jaxgng.calibration.cycles import Hypothesis, agreeing_cameras, choose_poses, poses_agree
from jaxgng.calibration.greedy import GreedyMerger
from jaxgng.calibration.joint import joint_refine, measure_overlap
from jaxgng.calibration.options import (
    MapOptions,
    resolve_options,
)
from jaxgng.calibration.pairs import DefaultRegister, default_refine
from jaxgng.calibration.placement import choose_reference, place_cameras
from jaxgng.calibration.posegraph import optimise_pose_graph, refine_dense
from jaxgng.calibration.result import MultiViewResult, merge_outputs
from jaxgng.calibration.visibility import MIN_SEEN, CameraView, pair_agreement
from jaxgng.gng.fitting import fit_batch, pad_clouds, prepare_points
from jaxgng.gng.state import export_graph, select
from jaxgng.io.units import cloud_extent, guess_units

Progress = Callable[[dict], None]
# After the joint refinement a placed camera is dropped when one other camera sees more than
# this many times the search's ``max_contradiction`` of its points in free space.
FINAL_SLACK = 1.5


def build_map(
    clouds,
    seed: int = 0,
    options: MapOptions | None = None,
    *,
    maps=None,
    viewpoints=None,
    register_fn=None,
    refine_fn=None,
    progress: Progress | None = None,
    **changes,
) -> MultiViewResult:
    """Calibrate several cameras from their clouds and merge them into one map.

    Args:
      clouds: a list of C >= 1 arrays f32[D_i, 3 | 6] (xyz in metres, rgb in [0, 1]), each in its
        own camera's frame, in no particular order.
      seed: integer seed of the map fits and the registrations (each pair's seed is
        ``pair_seed(seed, source cameras, target cameras)``).
      options: a ``MapOptions`` (default ``MapOptions()``; presets ``MapOptions.paper()`` etc.).
      maps: skip the fits and use these per-camera maps, one ``(nodes f32[m_c, F], edges
        i32[k_c, 2])`` per cloud in its camera's frame (e.g. loaded with ``jaxgng.io.load_map``).
      viewpoints: per camera f[3], the camera centre in its cloud's frame (default: the origin,
        a cloud in its camera's frame), or None for a cloud that is no single camera's view (a
        fused fragment, a map). The verified strategy tests free space from there; a cloud not
        seen from its viewpoint is detected and tested without.
      register_fn: replaces the pairwise registration: ``f(source f32[n, F], target f32[m, F],
        seed) -> object`` with ``transform`` (source -> target), ``fitness``, ``inlier_rmse``,
        ``success``. Default: ``jaxgng.registration.register`` with ``options.method``. It is
        called from ``options.workers`` threads at once (``workers=1`` for one that is not
        thread-safe).
      refine_fn: replaces the Colored ICP fine-tune of the merges: ``f(source, target, init) ->
        object`` like ``register_fn``'s.
      progress: called with dicts (``stage``, ``done``, ``total``) while working.
      **changes: ``MapOptions`` fields that replace those of ``options`` (e.g.
        ``build_map(clouds, refine="greedy", reference="largest")``).

    Returns:
      A ``MultiViewResult``.

    Raises:
      ValueError / TypeError: bad clouds or options, naming the fix.
    """
    start = time.perf_counter()
    opts = resolve_options(options, changes)
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise TypeError(f"seed must be an int; got {type(seed).__name__}")
    clouds = _check_clouds(clouds)
    n_cams = len(clouds)
    _check_reference(opts.reference, n_cams)
    viewpoints = _check_viewpoints(viewpoints, n_cams)
    workers = _workers(opts.workers, n_cams)
    if opts.pool == "process" and workers > 1 and register_fn is not None:
        _check_picklable(register_fn)  # before the fits, not after
    rounds = n_cams - 1 if opts.max_rounds is None else int(opts.max_rounds)
    seconds = {}

    tick = time.perf_counter()
    dense = [voxel(cloud, opts.voxel_size) for cloud in clouds]
    seconds["downsample"] = time.perf_counter() - tick

    tick = time.perf_counter()
    report(progress, stage="fit", done=0, total=n_cams)
    if maps is not None:
        maps = _check_maps(maps, n_cams)
    elif opts.representation == "gng":
        maps = _fit_maps(dense, clouds, opts.config, seed)
    else:
        maps = [(cloud, np.zeros((0, 2), np.int32)) for cloud in dense]
    report(progress, stage="fit", done=n_cams, total=n_cams)
    seconds["fit"] = time.perf_counter() - tick

    if opts.refine == "verified":
        return _build_verified(
            clouds,
            dense,
            maps,
            viewpoints,
            seed,
            opts,
            register_fn,
            workers,
            progress,
            seconds,
            start,
        )

    merger = GreedyMerger(
        [nodes for nodes, _ in maps],
        register_fn or DefaultRegister(opts.method),
        (refine_fn or default_refine()) if opts.icp else None,
        seed,
        progress,
        opts.min_color_agreement,
        workers=workers,
        pool=opts.pool,
        score=opts.score,
        hypotheses=opts.pair_hypotheses if opts.refine in ("cycles", "joint") else 1,
    )
    try:
        merger.run(rounds)
    finally:
        merger.close()
    seconds["register"] = merger.seconds_register
    seconds["icp"] = merger.seconds_icp
    ref = merger.reference_camera(opts.reference)
    greedy = merger.poses_to(ref)
    fine = None

    def fine_clouds():
        nonlocal fine
        if fine is None:
            fine = dense if not opts.fine_voxel else [voxel(c, opts.fine_voxel) for c in dense]
        return fine

    poses = greedy
    hypotheses = pair_hypotheses(merger.table)
    cycles = None
    if opts.refine == "posegraph":
        tick = time.perf_counter()
        poses = optimise_pose_graph(greedy, merger.pose_graph_edges(), reference=ref)
        seconds["posegraph"] = time.perf_counter() - tick
    elif opts.refine == "cycles":
        tick = time.perf_counter()
        cycles = choose_cycle_poses(n_cams, merger.table, ref, opts)
        seconds["cycles"] = time.perf_counter() - tick
        tick = time.perf_counter()
        poses = cycle_pose_graph(cycles.poses, merger.table, [m for m, _ in maps], ref, opts)
        seconds["posegraph"] = time.perf_counter() - tick
    elif opts.refine == "joint":
        report(progress, stage="joint", done=0, total=1)
        cycles, joint = cycle_joint_poses(fine_clouds(), merger.table, ref, opts, seconds)
        poses = joint.poses
        report(progress, stage="joint", done=1, total=1)
    if opts.final_icp and n_cams > 1 and opts.refine != "joint":
        tick = time.perf_counter()
        greedy = refine_dense(fine_clouds(), greedy, reference=ref)
        poses = (
            greedy if opts.refine == "greedy" else refine_dense(fine_clouds(), poses, reference=ref)
        )
        seconds["final_icp"] = time.perf_counter() - tick

    tick = time.perf_counter()
    cameras = _camera_report(fine_clouds(), poses, hypotheses, cycles, ref, opts)
    seconds["report"] = time.perf_counter() - tick
    tick = time.perf_counter()
    merged_cloud, merged_nodes, merged_edges, node_camera = merge_outputs(
        dense, maps, poses, opts.voxel_size
    )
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
        refine=opts.refine,
        maps=maps,
        cameras=cameras,
        cycle_poses=None if cycles is None else cycles.poses,
    )


def _build_verified(
    clouds, dense, maps, viewpoints, seed, opts, register_fn, workers, progress, seconds, start
):
    """The ``refine="verified"`` strategy (``jaxgng.calibration.candidates``,
    ``jaxgng.calibration.placement``, then the joint dense refinement)."""
    tick = time.perf_counter()
    fine = dense if not opts.fine_voxel else [voxel(c, opts.fine_voxel) for c in dense]
    # the distances of the dense checks scale with the clouds' resolution: the voxel size, or
    # the clouds' own spacing when they were not averaged
    fine_voxel = opts.fine_voxel or opts.voxel_size or max(spacing(c[:, :3]) for c in fine)
    cfg = opts.verification
    with concurrent.futures.ThreadPoolExecutor(max(1, min(workers, len(clouds)))) as pool:
        views = list(
            pool.map(
                lambda c: CameraView(
                    fine[c],
                    dense[c],
                    viewpoint=False if viewpoints[c] is None else viewpoints[c],
                    config=cfg.visibility,
                ),
                range(len(clouds)),
            )
        )
    viewpoints = [np.zeros(3) if v is None else v for v in viewpoints]  # normals face it
    seconds["views"] = time.perf_counter() - tick
    candidates, rows, seconds["register"] = pair_candidates(
        [nodes for nodes, _ in maps],
        views,
        viewpoints,
        fine_voxel,
        seed,
        cfg,
        register_fn=register_fn,
        workers=workers,
        progress=progress,
    )
    tick = time.perf_counter()
    ref = opts.reference
    if ref == "largest":
        ref = choose_reference(len(clouds), candidates, cfg)
    distance = cfg.distance * fine_voxel
    placement = place_cameras(views, candidates, ref, cfg, distance, workers)
    seconds["placement"] = time.perf_counter() - tick
    report(progress, stage="joint", done=0, total=1)
    tick = time.perf_counter()
    same = opts.joint.normal_neighbours == cfg.visibility.normal_neighbours
    joint = joint_refine(
        fine,
        placement.poses,
        reference=ref,
        config=opts.joint,
        viewpoints=viewpoints,
        prepared=[(v.tree, v.neighbours, v.normals) if same else None for v in views],
    )
    seconds["joint"] = time.perf_counter() - tick
    report(progress, stage="joint", done=1, total=1)
    tick = time.perf_counter()
    poses, status, reasons = list(joint.poses), list(placement.status), list(placement.reasons)
    final = _final_contradiction(views, poses, distance)
    for c, value in enumerate(final):
        # the refinement moves poses by millimetres, and the search compared every second
        # point: a placed pose is dropped only well past the search's bound
        if status[c] == "placed" and value > FINAL_SLACK * cfg.max_contradiction:
            # the refinement moved it where the others see free space: not trusted
            poses[c], status[c] = None, "contradicted"
            reasons[c] = (
                f"after the joint refinement its pose puts {100 * value:.1f} % of the points the "
                "other cameras see in their free space"
            )
    hypotheses = pair_hypotheses(rows)
    tolerance = (opts.cycle_rotation, opts.cycle_translation)
    agreeing = agreeing_cameras(len(poses), hypotheses, poses, tolerance)
    cameras = []
    for c, pose in enumerate(poses):
        scores = placement.scores[c] or {}
        cameras.append(
            {
                "camera": c,
                "placed": pose is not None,
                "status": status[c],
                "reason": reasons[c],
                "overlap": joint.overlap[c] if pose is not None else None,
                "residual_m": joint.residual[c] if pose is not None else None,
                "contradiction": final[c] if pose is not None else scores.get("contradiction"),
                "runner_up": scores.get("runner_up"),
                "agreeing": agreeing[c],
                "cycle_confirmed": bool(pose is not None and (c == ref or len(agreeing[c]) >= 2)),
                "sees_free_space": views[c].sees_free_space,
            }
        )
    seconds["report"] = time.perf_counter() - tick
    tick = time.perf_counter()
    merged_cloud, merged_nodes, merged_edges, node_camera = merge_outputs(
        dense, maps, poses, opts.voxel_size
    )
    seconds["merge"] = time.perf_counter() - tick
    seconds["total"] = time.perf_counter() - start
    placed = sorted(c for c, p in enumerate(poses) if p is not None)
    groups = [placed] + [[c] for c in range(len(poses)) if poses[c] is None]
    pair_seconds = float(sum(row["seconds"] for row in rows))
    wall = float(seconds["register"])
    return MultiViewResult(
        poses=poses,
        connected=[p is not None for p in poses],
        reference=ref,
        merged_cloud=merged_cloud,
        merged_nodes=merged_nodes,
        merged_edges=merged_edges,
        node_camera=node_camera,
        seconds=seconds,
        registration={
            "pairs": len(rows),
            "pair_seconds": pair_seconds,
            "seconds_per_pair": pair_seconds / len(rows) if rows else 0.0,
            "wall_seconds": wall,
            "start_seconds": 0.0,
            "concurrency": pair_seconds / wall if wall > 0 else 1.0,
            "workers": workers,
            "pool": "thread",
            "rounds": [len(rows)],
        },
        pairs=rows,
        merges=[],
        groups=groups,
        greedy_poses=None,
        refine=opts.refine,
        maps=maps,
        cameras=cameras,
        cycle_poses=None,
        placement_poses=placement.poses,
    )


def _final_contradiction(views, poses, distance) -> list:
    """Per camera the largest fraction, over the other placed cameras, of the points seen that
    its pose contradicts (both directions; at least ``MIN_SEEN`` counted), 0.0 for an unplaced
    camera or one alone."""
    out = []
    for c, pose in enumerate(poses):
        worst = 0.0
        if pose is not None:
            for q, other in enumerate(poses):
                if q != c and other is not None:
                    a = pair_agreement(views[c], views[q], np.linalg.inv(other) @ pose, distance)
                    worst = max(worst, a.contradicting / max(a.seen, MIN_SEEN))
        out.append(worst)
    return out


def _check_viewpoints(viewpoints, n_cams) -> list:
    """Per camera f64[3] its camera centre, or None: the cloud is no single camera's view."""
    if viewpoints is None:
        return [np.zeros(3) for _ in range(n_cams)]
    if not isinstance(viewpoints, (list, tuple)) or len(viewpoints) != n_cams:
        raise ValueError(
            f"viewpoints must be a list of {n_cams} camera centres [3] (or None for a cloud "
            "that is no single camera's view), one per cloud"
        )
    out = []
    for c, point in enumerate(viewpoints):
        if point is None:
            out.append(None)
            continue
        point = np.asarray(point, np.float64)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(
                f"viewpoints[{c}] must be a finite xyz point [3] or None; got {point!r}"
            )
        out.append(point)
    return out


def cycle_joint_poses(fine, pairs, reference, options, seconds=None):
    """The ``refine="joint"`` stage: poses chosen by cycle consistency, then refined jointly.

    Args:
      fine: per camera f32[D_c, 3 | 6] dense cloud in its own frame (the ``fine_voxel`` clouds).
      pairs: the pairwise registration table (``MultiViewResult.pairs``).
      reference: the reference camera.
      options: a ``MapOptions`` (its cycle tolerances and ``joint``).
      seconds: a dict that receives the stages' ``cycles`` and ``joint`` wall times, or None.

    Returns:
      ``(CyclePoses, JointResult)``.
    """
    tick = time.perf_counter()
    cycles = choose_cycle_poses(len(fine), pairs, reference, options)
    middle = time.perf_counter()
    joint = joint_refine(fine, cycles.poses, reference=reference, config=options.joint)
    if seconds is not None:
        seconds["cycles"] = middle - tick
        seconds["joint"] = time.perf_counter() - middle
    return cycles, joint


def choose_cycle_poses(n_cams, pairs, reference, options):
    """``jaxgng.calibration.cycles.choose_poses`` on the table's single-camera registrations."""
    return choose_poses(
        n_cams,
        pair_hypotheses(pairs),
        reference=reference,
        rotation_tolerance=options.cycle_rotation,
        translation_tolerance=options.cycle_translation,
        near_miss_fitness=options.cycle_near_miss,
    )


def cycle_pose_graph(poses, pairs, nodes, reference, options):
    """The ``refine="cycles"`` stage: a pose graph over the registrations the cycle-checked
    poses agree with (both directions), from those poses; information from the maps ``nodes``
    (per camera f32[m_c, F]). A registration that disagrees (a flip) does not enter."""
    tolerance = (options.cycle_rotation, options.cycle_translation)
    edges = []
    for h in pair_hypotheses(pairs):
        s, t = h.source, h.target
        if poses[s] is None or poses[t] is None:
            continue
        # camera s -> reference through the registration, against s's chosen pose
        if poses_agree(poses[t] @ h.transform, poses[s], tolerance):
            edges.append((s, t, h.transform, False, nodes[s], nodes[t]))
    return optimise_pose_graph(poses, edges, reference=reference)


def pair_hypotheses(pairs) -> list:
    """The hypotheses the cycle check chooses from: every registration of two single cameras in
    the table (the greedy's first round, both directions), accepted or not."""
    hypotheses = []
    for row in pairs:
        if len(row["source"]) == 1 and len(row["target"]) == 1:
            source, target = row["source"][0], row["target"][0]
            hypotheses.append(
                Hypothesis(
                    source=source,
                    target=target,
                    transform=np.asarray(row["transform"], np.float64),
                    fitness=float(row["fitness"]),
                    success=bool(row["accepted"]),
                )
            )
            for other in row.get("alternatives", ()):  # lower-ranked RANSAC hypotheses
                hypotheses.append(
                    Hypothesis(
                        source=source,
                        target=target,
                        transform=np.asarray(other["transform"], np.float64),
                        fitness=float(other["fitness"]),
                        success=bool(other["success"]),
                    )
                )
    return hypotheses


def _camera_report(fine, poses, hypotheses, cycles, reference, opts) -> list:
    """Per camera: placed, overlap and residual against the others, cycle confirmation."""
    tolerance = (opts.cycle_rotation, opts.cycle_translation)
    agreeing = agreeing_cameras(len(poses), hypotheses, poses, tolerance)
    overlap, residual = measure_overlap(fine, poses, distance=opts.joint.distances[-1])
    rows = []
    for c, pose in enumerate(poses):
        confirmed = pose is not None and (
            c == reference or len(agreeing[c]) >= 2 or (cycles is not None and cycles.confirmed[c])
        )
        rows.append(
            {
                "camera": c,
                "placed": pose is not None,
                "overlap": overlap[c],
                "residual_m": residual[c],
                "agreeing": agreeing[c],
                "cycle_confirmed": bool(confirmed),
            }
        )
    return rows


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
        cloud = check_points(cloud, f"clouds[{c}]", min_points=2)
        _warn_if_not_metres(cloud, c)
        checked.append(cloud)
    widths = {cloud.shape[1] for cloud in checked}
    if len(widths) != 1:
        raise ValueError(
            "clouds must all be xyz [D, 3] or all xyz + rgb [D, 6]; got widths "
            f"{[cloud.shape[1] for cloud in checked]}"
        )
    return checked


def _warn_if_not_metres(cloud, c) -> None:
    """Every distance of a calibration is in metres: a cloud whose size says millimetres or
    centimetres (``jaxgng.io.units.guess_units``) calibrates to garbage without an error."""

    unit = guess_units(cloud)
    if unit != "m":
        warnings.warn(
            f"clouds[{c}] spans {cloud_extent(cloud):.0f} units, more than a room in metres; "
            f"every distance of build_map is in metres: if the clouds are in {unit}, convert "
            f"them first (jaxgng.io.units.to_metres(cloud, {unit!r}))",
            UserWarning,
            stacklevel=4,
        )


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


def _check_reference(reference, n_cams) -> None:
    if not isinstance(reference, str) and not 0 <= reference < n_cams:
        raise ValueError(
            f"reference must be a camera index in 0..{n_cams - 1} for {n_cams} clouds; "
            f"got {reference}"
        )


def _workers(workers, n_cams) -> int:
    if workers is None:
        return max(1, min(_cpu_count(), n_cams * (n_cams - 1)))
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
