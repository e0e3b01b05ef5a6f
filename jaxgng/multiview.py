"""Multi-camera 3D environmental map building (section 4.2, Fig. 11): ``build_map``.

``build_map(clouds, seed=0)`` fits one map per camera, registers every map against every other
and places the cameras by one of three strategies (``MapOptions.refine``):

* ``"greedy"``: the paper's greedy merging (``jaxgng.greedy``);
* ``"posegraph"``: greedy, then Open3D's pose graph over every accepted registration
  (``jaxgng.posegraph``);
* ``"joint"`` (default): the cameras placed through pairwise hypotheses that cameras cycles confirm
  (``jaxgng.cycles``: a flip that wins a pair loses the cycle), then all poses refined at once on
  the dense clouds (``jaxgng.joint``).

Cameras that cannot be placed reliably are reported with ``pose=None`` and ``connected=False``:
a camera is never placed at a guessed pose. ``MultiViewResult.cameras`` says per camera how far to
trust its pose: its overlap with the others, its residual, and whether a cycle confirms it.
Options live in the frozen ``MapOptions`` (presets for the paper and the baselines of Table 7);
the result type and the merged output are in ``jaxgng.merged``.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import time
from collections.abc import Callable

import jax
import numpy as np

from jaxgng._clouds import report, voxel
from jaxgng.config import GNGConfig
from jaxgng.cycles import Hypothesis, agreeing_cameras, choose_poses, poses_agree
from jaxgng.fitting import fit_batch, pad_clouds, prepare_points
from jaxgng.greedy import (  # colour_fitness, pair_seed: re-exported (their old home)
    SCORES,
    DefaultRegister,
    GreedyMerger,
    colour_fitness,
    default_refine,
    pair_seed,
)
from jaxgng.joint import JointConfig, joint_refine, measure_overlap
from jaxgng.merged import MultiViewResult, merge_outputs
from jaxgng.posegraph import optimise_pose_graph, refine_dense
from jaxgng.state import export_graph, select

REFINES = ("greedy", "posegraph", "cycles", "joint")
REPRESENTATIONS = ("gng", "voxel")
METHODS = ("ransac", "open3d_ransac", "fgr")
POOLS = ("thread", "process")
Progress = Callable[[dict], None]

__all__ = [
    "MapOptions",
    "MultiViewResult",
    "build_map",
    "colour_fitness",
    "optimise_pose_graph",
    "pair_seed",
    "refine_dense",
]


@dataclasses.dataclass(frozen=True)
class MapOptions:
    """Options of ``build_map``, grouped by what they choose. Frozen and validated.

    The strategy:
      refine: ``"joint"`` (default: cycle-checked poses, then joint dense refinement),
        ``"greedy"`` (the paper's merging alone) or ``"posegraph"`` (greedy, then a pose graph
        over the merges and every accepted single-camera registration, both directions).
      reference: the camera whose frame the poses are in: an index (default 0), or
        ``"largest"``: the lowest camera of the largest connected group of the greedy merging.

    The maps (section 4.2):
      config: the ``GNGConfig`` of the per-camera maps.
      voxel_size: the voxel edge (metres) the clouds are averaged at before fitting (the
        paper's 0.01), also that of the merged cloud.
      representation: ``"gng"`` (the maps) or ``"voxel"`` (the voxel clouds themselves: the
        voxel-only baseline).

    The pairwise registrations and the greedy merging:
      method: ``"ransac"``, ``"open3d_ransac"`` or ``"fgr"``.
      icp: fine-tune every greedy merge with Colored ICP on the two merged maps.
      max_rounds: stop merging after this many rounds (None: C - 1, the most needed).
      score: what ranks a group's accepted matches: ``"colour_fitness"`` (default: the fraction
        of source nodes matched within the evaluation distance *and* in colour, after the
        refinement), ``"fitness"`` (the same without the colour test) or ``"ransac_fitness"``
        (the paper: RANSAC's inliers over the source nodes, before the refinement).
      min_colour_agreement: accept a registration only when at least this fraction of its
        geometric inliers also match in colour; 0 (default) turns the check off.

    The dense stage:
      fine_voxel: the voxel edge (metres) of the clouds the dense refinements and the per-camera
        overlap work on; 0 uses the ``voxel_size`` clouds.
      joint: the ``JointConfig`` of the joint dense refinement (``refine="joint"``).
      pair_hypotheses: distinct RANSAC hypotheses kept per pair of cameras for the cycle check
        (``refine="cycles"`` / ``"joint"``): the registration and up to ``pair_hypotheses - 1``
        lower-ranked ones (``register_fn.hypotheses``; the default registration's needs
        ``jaxgng.registration.register_hypotheses``). 1 (default): the registrations alone.
      cycle_rotation, cycle_translation: degrees and metres within which two paths around a
        cycle of cameras agree (``jaxgng.cycles``).
      final_icp: after everything, Colored ICP of every camera's ``fine_voxel`` cloud against
        all the others' (``refine_dense``, camera by camera; greedy and pose graph).

    Execution (results do not depend on these):
      workers: pairwise registrations at once (None: the CPU cores this process may use).
      pool: ``"thread"`` or ``"process"`` (spawned workers; ``register_fn`` must pickle).
    """

    refine: str = "joint"
    reference: int | str = 0
    config: GNGConfig = GNGConfig()  # noqa: RUF009 (frozen, hashable)
    voxel_size: float = 0.01
    representation: str = "gng"
    method: str = "ransac"
    icp: bool = True
    max_rounds: int | None = None
    score: str = "colour_fitness"
    min_colour_agreement: float = 0.0
    fine_voxel: float = 0.02
    joint: JointConfig = JointConfig()  # noqa: RUF009 (frozen, hashable)
    pair_hypotheses: int = 1
    cycle_rotation: float = 5.0
    cycle_translation: float = 0.2
    final_icp: bool = False
    workers: int | None = None
    pool: str = "thread"

    def __post_init__(self):
        choices = (
            ("refine", REFINES),
            ("representation", REPRESENTATIONS),
            ("method", METHODS),
            ("score", SCORES),
            ("pool", POOLS),
        )
        for name, allowed in choices:
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}; got {getattr(self, name)!r}")
        if not isinstance(self.config, GNGConfig):
            raise TypeError(f"config must be a jaxgng.GNGConfig; got {type(self.config).__name__}")
        if not isinstance(self.joint, JointConfig):
            raise TypeError(f"joint must be a jaxgng.joint.JointConfig; got {self.joint!r}")
        for name in ("voxel_size", "fine_voxel"):
            value = getattr(self, name)
            if not (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and np.isfinite(value)
                and value >= 0
            ):
                raise ValueError(f"{name} must be a number >= 0 (0: no averaging); got {value!r}")
        for name in ("cycle_rotation", "cycle_translation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number; got {value!r}")
        if not 0.0 <= float(self.min_colour_agreement) <= 1.0:
            raise ValueError(
                f"min_colour_agreement must lie in [0, 1]; got {self.min_colour_agreement!r}"
            )
        if self.max_rounds is not None and not (
            isinstance(self.max_rounds, (int, np.integer))
            and not isinstance(self.max_rounds, bool)
            and self.max_rounds >= 0
        ):
            raise ValueError(f"max_rounds must be an int >= 0 or None; got {self.max_rounds!r}")
        if not (
            isinstance(self.pair_hypotheses, (int, np.integer))
            and not isinstance(self.pair_hypotheses, bool)
            and self.pair_hypotheses >= 1
        ):
            raise ValueError(f"pair_hypotheses must be an int >= 1; got {self.pair_hypotheses!r}")
        _check_reference_type(self.reference)
        _check_workers_type(self.workers)

    @classmethod
    def paper(cls, **changes) -> MapOptions:
        """The paper's method: GNG maps, RANSAC, greedy merging with Colored ICP."""
        return cls(refine="greedy", **changes)

    @classmethod
    def posegraph(cls, **changes) -> MapOptions:
        """Greedy merging, then the pose graph (session 3's option)."""
        return cls(refine="posegraph", **changes)

    @classmethod
    def fgr_baseline(cls, **changes) -> MapOptions:
        """Table 7's FGR baseline: the maps, Fast Global Registration, greedy merging."""
        return cls(refine="greedy", method="fgr", **changes)

    @classmethod
    def voxel_baseline(cls, voxel_size: float = 0.03, **changes) -> MapOptions:
        """Table 7's voxel-only baseline: the voxel clouds themselves, RANSAC, greedy merging."""
        return cls(refine="greedy", representation="voxel", voxel_size=voxel_size, **changes)


OPTION_NAMES = tuple(field.name for field in dataclasses.fields(MapOptions))


def build_map(
    clouds,
    seed: int = 0,
    options: MapOptions | None = None,
    *,
    maps=None,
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
    opts = _options(options, changes)
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise TypeError(f"seed must be an int; got {type(seed).__name__}")
    clouds = _check_clouds(clouds)
    n_cams = len(clouds)
    _check_reference(opts.reference, n_cams)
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

    merger = GreedyMerger(
        [nodes for nodes, _ in maps],
        register_fn or DefaultRegister(opts.method),
        (refine_fn or default_refine()) if opts.icp else None,
        seed,
        progress,
        opts.min_colour_agreement,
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
    """``jaxgng.cycles.choose_poses`` on the table's single-camera registrations."""
    return choose_poses(
        n_cams,
        pair_hypotheses(pairs),
        reference=reference,
        rotation_tolerance=options.cycle_rotation,
        translation_tolerance=options.cycle_translation,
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


def _options(options, changes) -> MapOptions:
    if options is None:
        options = MapOptions()
    elif not isinstance(options, MapOptions):
        raise TypeError(f"options must be a jaxgng.multiview.MapOptions; got {options!r}")
    unknown = sorted(set(changes) - set(OPTION_NAMES))
    if unknown:
        raise TypeError(
            f"build_map got unknown options {unknown}; MapOptions fields are {list(OPTION_NAMES)}"
        )
    return dataclasses.replace(options, **changes) if changes else options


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


def _check_reference_type(reference) -> None:
    if isinstance(reference, str):
        if reference != "largest":
            raise ValueError(f'reference must be a camera index or "largest"; got {reference!r}')
        return
    if not isinstance(reference, (int, np.integer)) or isinstance(reference, bool):
        raise TypeError(
            f'reference must be a camera index (int) or "largest"; got {type(reference).__name__}'
        )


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


def _check_workers_type(workers) -> None:
    if workers is None:
        return
    if not isinstance(workers, (int, np.integer)) or isinstance(workers, bool):
        raise TypeError(
            f"workers must be a positive int (1: one pair at a time) or None; got "
            f"{type(workers).__name__}"
        )
    if workers < 1:
        raise ValueError(f"workers must be >= 1 (1: one pair at a time); got {workers}")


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
