"""Calibration against exact truth: the augmented ICL-NUIM living room (rendered, exact poses).

    python -m experiments.studies.exact_truth --out results/exact_truth  # 6 sets, 2 depths, 2 seeds
    python -m experiments.studies.exact_truth --smoke --out /tmp/exact_truth  # 3 cameras, 1 seed

Sets (five frames each, ``SETS``): three around the coffee table at 1.6-2.3 m height looking down
30-45 degrees (a square table on a square rug: the middle of every view is 4-fold symmetric), one
mixing those with views of the window and the sofa, the example set of the data README, and the
issue's first set. Depth is the clean render, or the clean render through
``jaxgng.scenes.depth_noise.add_kinect_noise`` (the published Kinect-like model; seed ``1000 * seed
+ frame / 20``). Each trial shuffles the camera order (``numpy.random.default_rng([seed, 5])``);
each cloud stays in its own camera frame (OpenCV axes, as ``read_rgbd_frame`` gives it).

Methods, on the same clouds:

* ``default``: ``jaxgng.build_map(clouds, seed=seed)`` (verified placement, joint refinement);
* ``paper greedy``: ``MapOptions.paper()`` on the same maps (its fit time added);
* ``Open3D multiway``: Open3D 0.20's own recipe (``open3d_multiway``, after
  shared/notes/open3d-multiway.md): 5 cm FPFH + RANSAC per pair, point-to-plane ICP at 5 and
  2 cm, a maximum spanning tree on ICP fitness, then ``global_optimization``; it places every
  camera, always;
* ``floor``: the joint refinement started at the truth (``jaxgng.calibration.joint.joint_refine``):
how far
  the dense optimum sits from the exact poses, the error no start can beat with that objective.

Scored per non-reference camera against the truth in the method's reference camera's frame:
rotation error and camera-centre error. "wrong" counts cameras placed beyond 15 deg / 30 cm.
Times are wall seconds per set after compilation (a warm-up set runs first, untimed; a set
that compiles programs of its own, for cloud sizes no earlier set had, is built a second time
and that call is timed, the first call's time and programs kept in the JSON as ``first_call``).
Writes exact_truth.md and exact_truth.json (after every trial, so a cut-short run keeps what it
did).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from experiments._shared.poses import pose_errors, random_rigid
from experiments._shared.results import commit, load_average

SETS = {
    "table-1": (2460, 2560, 2660, 2760, 2860),
    "table-2": (2440, 2540, 2640, 2740, 2840),
    "table-3": (2520, 2600, 2640, 2800, 2860),
    "table-window": (1400, 1460, 1880, 2440, 2500),
    "table-sofa": (1440, 1520, 2500, 2620, 2780),
    "readme": (0, 100, 280, 340, 420),
}
SMOKE_SET = {"readme-3": (0, 100, 280)}
# 7-Scenes RedKitchen 4-camera sets, none of the public 5-view set's frames (0, 300, 450, 850,
# 950), each camera overlapping two others by 15 % or more at 3 cm (ground truth)
SEVEN_SCENES = {
    "7scenes-a": (270, 510, 630, 830),
    "7scenes-b": (40, 190, 750, 940),
    "7scenes-c": (490, 620, 760, 930),
    "7scenes-d": (280, 580, 790, 860),
}
# the 7-Scenes ground truth sits 1-14 cm from the data's own alignment (shared/data/README.md):
# a camera within this of it is as right as that truth can tell
SEVEN_SCENES_LIMIT = (2.0, 0.08)
INTRINSICS = dict(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
WRONG = (15.0, 0.30)
METHODS = ("default", "paper greedy", "Open3D multiway", "floor")


def data_root() -> Path:
    from jaxgng._util.data import require_data_dir

    return require_data_dir() / "iclnuim_livingroom1"


def read_trajectory(root: Path) -> dict:
    """Frame index -> f64[4, 4] camera-to-world, from the Redwood ``.log`` trajectory."""
    lines = [line.split() for line in (root / "livingroom1-traj.txt").read_text().splitlines()]
    lines = [line for line in lines if line]
    poses = {}
    for block in range(0, len(lines) - 4, 5):
        poses[int(lines[block][0])] = np.array(lines[block + 1 : block + 5], dtype=np.float64)
    return poses


def read_view(root: Path, frame: int, noisy: bool, seed: int) -> np.ndarray:
    """f32[D, 6] cloud of one frame in its camera frame, clean or with Kinect-like noise."""
    from jaxgng.io import Intrinsics, read_color, read_depth, rgbd_to_cloud
    from jaxgng.scenes.depth_noise import add_kinect_noise

    depth = read_depth(root / "depth" / f"{frame:05d}.png")
    if noisy:
        depth = add_kinect_noise(depth, seed=1000 * seed + frame // 20)
    color = read_color(root / "image" / f"{frame:05d}.jpg")
    return rgbd_to_cloud(color, depth, Intrinsics(**INTRINSICS))


def open3d_multiway(clouds) -> list:
    """Open3D's multiway registration recipe; per camera f64[4, 4] camera -> camera 0."""
    from jaxgng._util.open3d import open3d
    from jaxgng.registration.inputs import to_point_cloud

    o3d = open3d()
    reg = o3d.pipelines.registration
    coarse, fine, features = [], [], []
    for cloud in clouds:
        full = to_point_cloud(cloud)
        down = full.voxel_down_sample(0.05)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.1, max_nn=30))
        features.append(
            reg.compute_fpfh_feature(
                down, o3d.geometry.KDTreeSearchParamHybrid(radius=0.25, max_nn=100)
            )
        )
        dense = full.voxel_down_sample(0.02)
        dense.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.04, max_nn=30))
        coarse.append(down)
        fine.append(dense)
    n = len(clouds)
    edges = {}
    o3d.utility.random.seed(0)
    for s in range(n):
        for t in range(s + 1, n):
            ransac = reg.registration_ransac_based_on_feature_matching(
                coarse[s],
                coarse[t],
                features[s],
                features[t],
                True,
                0.075,
                reg.TransformationEstimationPointToPoint(False),
                3,
                [
                    reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                    reg.CorrespondenceCheckerBasedOnDistance(0.075),
                ],
                reg.RANSACConvergenceCriteria(100000, 0.999),
            )
            transform = ransac.transformation
            for distance in (0.05, 0.02):
                transform = reg.registration_icp(
                    fine[s],
                    fine[t],
                    distance,
                    transform,
                    reg.TransformationEstimationPointToPlane(),
                ).transformation
            information = reg.get_information_matrix_from_point_clouds(
                fine[s], fine[t], 0.02, transform
            )
            fitness = reg.evaluate_registration(fine[s], fine[t], 0.02, transform).fitness
            edges[(s, t)] = (np.asarray(transform), information, fitness)
    # a maximum spanning tree on fitness from camera 0 (Prim): its edges certain
    poses = {0: np.eye(4)}
    tree = set()
    while len(poses) < n:
        best = None
        for (s, t), (_, _, fitness) in edges.items():
            if (s in poses) != (t in poses) and (best is None or fitness > best[0]):
                best = (fitness, s, t)
        _, s, t = best
        transform = edges[(s, t)][0]  # s -> t
        if s in poses:
            poses[t] = poses[s] @ np.linalg.inv(transform)
        else:
            poses[s] = poses[t] @ transform
        tree.add((s, t))
    graph = reg.PoseGraph()
    for c in range(n):
        graph.nodes.append(reg.PoseGraphNode(poses[c]))
    for (s, t), (transform, information, _) in edges.items():
        graph.edges.append(
            reg.PoseGraphEdge(s, t, transform, information, uncertain=(s, t) not in tree)
        )
    reg.global_optimization(
        graph,
        reg.GlobalOptimizationLevenbergMarquardt(),
        reg.GlobalOptimizationConvergenceCriteria(),
        reg.GlobalOptimizationOption(
            max_correspondence_distance=0.03, edge_prune_threshold=0.25, reference_node=0
        ),
    )
    return [np.asarray(node.pose) for node in graph.nodes]


def score(poses, reference, frames, truth) -> list:
    """Per non-reference camera: its frame, placed, rotation (deg) and camera-centre error (m)."""
    rows = []
    for c, pose in enumerate(poses):
        if c == reference:
            continue
        row = {"frame": int(frames[c]), "placed": pose is not None}
        if pose is not None:
            expected = np.linalg.inv(truth[frames[reference]]) @ truth[frames[c]]
            rotation, translation = pose_errors(np.asarray(pose), expected)
            row.update(rotation_deg=rotation, translation_m=translation)
        rows.append(row)
    return rows


def read_7scenes(frames, seed):
    """The frames' clouds, each under its own random rigid transform G (uniform rotation, up to
    1 m per axis; ``numpy.random.default_rng([seed, 4, 7])``), their camera centres in the moved
    clouds' frames, and ``{frame: truth}`` with the truth moved to match (camera-to-world
    ``P G^-1``)."""
    from jaxgng._util.data import require_data_dir
    from jaxgng.io import Intrinsics, read_pose, read_rgbd_frame

    root = require_data_dir() / "7scenes_redkitchen"
    intrinsics = Intrinsics.from_file(root / "camera-intrinsics.txt")
    rng = np.random.default_rng([seed, len(frames), 7])
    clouds, centres, truth = [], [], {}
    for frame in frames:
        stem = root / "frames" / f"frame-{frame:06d}"
        cloud = read_rgbd_frame(f"{stem}.color.jpg", f"{stem}.depth.png", intrinsics)
        move = random_rigid(rng)
        cloud[:, :3] = cloud[:, :3] @ move[:3, :3].T.astype(np.float32) + move[:3, 3]
        clouds.append(cloud)
        centres.append(move[:3, 3].copy())
        truth[frame] = read_pose(f"{stem}.pose.txt") @ np.linalg.inv(move)
    return clouds, centres, truth


def run_trial(name, frames, noisy, seed, methods, truth, root):
    import jaxgng
    from jaxgng._util.geometry import voxel
    from jaxgng.calibration.joint import joint_refine

    order = [int(i) for i in np.random.default_rng([seed, len(frames)]).permutation(len(frames))]
    shuffled = [frames[i] for i in order]
    viewpoints = None
    if name in SEVEN_SCENES:
        clouds, viewpoints, truth = read_7scenes(shuffled, seed)
    else:
        clouds = [read_view(root, frame, noisy, seed) for frame in shuffled]
    out = []

    def record(method, poses, reference, seconds, extra=None):
        cameras = score(poses, reference, shuffled, truth)
        out.append(
            {
                "set": name,
                "depth": "kinect" if name in SEVEN_SCENES else ("noisy" if noisy else "clean"),
                "seed": seed,
                "method": method,
                "frames": shuffled,
                "reference_frame": int(shuffled[reference]),
                "seconds": seconds,
                "cameras": cameras,
                **(extra or {}),
            }
        )

    result, seconds, first = warm_build_map(clouds, seed=seed, viewpoints=viewpoints)
    if "default" in methods:
        record(
            "default",
            result.poses,
            result.reference,
            seconds,
            {
                "first_call": first,
                "stages": {k: round(v, 3) for k, v in result.seconds.items()},
                "status": [row["status"] for row in result.cameras],
                "reasons": [row["reason"] for row in result.cameras],
            },
        )
    if "paper greedy" in methods:
        start = time.perf_counter()
        paper = jaxgng.build_map(
            clouds, seed=seed, options=jaxgng.MapOptions.paper(), maps=result.maps
        )
        seconds = time.perf_counter() - start + result.seconds["fit"]
        record("paper greedy", paper.poses, paper.reference, seconds)
    if "Open3D multiway" in methods:
        start = time.perf_counter()
        poses = open3d_multiway(clouds)
        record("Open3D multiway", poses, 0, time.perf_counter() - start)
    if "floor" in methods:
        reference = result.reference
        truths = [np.linalg.inv(truth[shuffled[reference]]) @ truth[frame] for frame in shuffled]
        fine = [voxel(voxel(cloud, 0.01), 0.02) for cloud in clouds]
        start = time.perf_counter()
        floor = joint_refine(fine, truths, reference=reference)
        record("floor", floor.poses, reference, time.perf_counter() - start)
    return out


def warm_build_map(clouds, **kwargs):
    """``build_map`` timed after compilation: (result, wall s, the first call's record or None).

    A set whose clouds fall in size buckets no earlier set used builds (or reads from the
    persistent cache) the fit's programs for them; that set is built again and the second,
    compiled call is the one timed (build_map is deterministic: the same result, bit for bit).
    """
    import jaxgng
    from jaxgng._compile.buckets import count_compilations

    with count_compilations() as programs:
        start = time.perf_counter()
        result = jaxgng.build_map(clouds, **kwargs)
        seconds = time.perf_counter() - start
    if not (programs.count or programs.loaded):
        return result, seconds, None
    first = {
        "seconds": round(seconds, 3),
        "programs_built": programs.count,
        "programs_read": programs.loaded,
        "compile_seconds": round(programs.seconds, 3),
    }
    start = time.perf_counter()
    result = jaxgng.build_map(clouds, **kwargs)
    return result, time.perf_counter() - start, first


def within(camera, bounds) -> bool:
    return camera["rotation_deg"] <= bounds[0] and camera["translation_m"] <= bounds[1]


def summarise(trials) -> list:
    rows, keys = [], []
    for trial in trials:
        key = (trial["set"], trial["depth"], trial["method"])
        if key not in keys:
            keys.append(key)
    totals = {}
    for trial in trials:
        totals.setdefault(("all", trial["depth"], trial["method"]), []).append(trial)
    groups = [
        (key, [t for t in trials if (t["set"], t["depth"], t["method"]) == key]) for key in keys
    ]
    groups += sorted(totals.items())
    for key, group in groups:
        cams = [c for t in group for c in t["cameras"]]
        placed = [c for c in cams if c["placed"]]
        wrong = [c for c in placed if c["rotation_deg"] > WRONG[0] or c["translation_m"] > WRONG[1]]
        right = [c for c in placed if c not in wrong]
        rot = np.array([c["rotation_deg"] for c in right])
        tra = np.array([c["translation_m"] for c in right])
        rows.append(
            {
                "set": key[0],
                "depth": key[1],
                "method": key[2],
                "trials": len(group),
                "cameras": len(cams),
                "placed": len(placed),
                "wrong": len(wrong),
                "within_limit": sum(within(c, SEVEN_SCENES_LIMIT) for c in placed)
                if key[1] == "kinect"
                else None,
                "median_rotation_deg": float(np.median(rot)) if len(rot) else None,
                "median_translation_m": float(np.median(tra)) if len(tra) else None,
                "max_rotation_deg": float(rot.max()) if len(rot) else None,
                "max_translation_m": float(tra.max()) if len(tra) else None,
                "mean_seconds": float(np.mean([t["seconds"] for t in group])),
                "max_seconds": float(np.max([t["seconds"] for t in group])),
            }
        )
    return rows


def markdown(rows) -> str:
    def f(value, scale=1.0, digits=2):
        return "-" if value is None else f"{value * scale:.{digits}f}"

    lines = [
        "| set | depth | method | placed | wrong (> 15°/30 cm) | median rot (°) | "
        "median trans (cm) | max rot (°) | max trans (cm) | s per set (mean / max) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    note = "within 2°/8 cm"
    for row in rows:
        bold = "**" if row["set"] == "all" else ""
        lines.append(
            f"| {bold}{row['set']}{bold} | {row['depth']} | {row['method']} | "
            f"{row['placed']}/{row['cameras']}"
            + ("" if row["within_limit"] is None else f" ({row['within_limit']} {note})")
            + f" | {row['wrong']} | "
            f"{f(row['median_rotation_deg'])} | {f(row['median_translation_m'], 100, 2)} | "
            f"{f(row['max_rotation_deg'])} | {f(row['max_translation_m'], 100, 2)} | "
            f"{row['mean_seconds']:.1f} / {row['max_seconds']:.1f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("results/exact_truth"))
    parser.add_argument("--seeds", type=int, default=2)
    every = [*SETS, *SEVEN_SCENES]
    parser.add_argument("--sets", nargs="+", default=every, choices=every)
    parser.add_argument(
        "--depth", nargs="+", default=["clean", "noisy"], choices=["clean", "noisy"]
    )
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--smoke", action="store_true", help="3 cameras, clean, 1 seed, default")
    args = parser.parse_args(argv)
    sets = SMOKE_SET if args.smoke else {n: {**SETS, **SEVEN_SCENES}[n] for n in args.sets}
    if args.smoke:
        args.seeds, args.depth, args.methods = 1, ["clean"], ["default", "floor"]
    args.out.mkdir(parents=True, exist_ok=True)
    root = data_root()
    truth = read_trajectory(root)
    import jaxgng

    if not args.smoke:  # compile before timing: the fits' programs and the joint refinement's
        warm = [read_view(root, frame, False, 0) for frame in (0, 100, 280)]
        jaxgng.build_map(warm, seed=0)
    command = "python -m experiments.studies.exact_truth " + (
        "--smoke"
        if args.smoke
        else f"--seeds {args.seeds} --sets {' '.join(args.sets)} --depth {' '.join(args.depth)}"
        + ("" if args.methods == list(METHODS) else f" --methods {' '.join(args.methods)}")
    )
    load, head = [load_average()], commit()
    trials = []
    for seed in range(args.seeds):
        for depth in args.depth:
            for name, frames in sets.items():
                if name in SEVEN_SCENES and depth != args.depth[0]:
                    continue  # real Kinect depth: one run per seed
                for trial in run_trial(
                    name, frames, depth == "noisy", seed, args.methods, truth, root
                ):
                    trials.append(trial)
                    errors = [
                        (round(c["rotation_deg"], 2), round(100 * c["translation_m"], 1))
                        if c["placed"]
                        else None
                        for c in trial["cameras"]
                    ]
                    print(
                        f"{name} {depth} seed {seed} | {trial['method']}: "
                        f"{trial['seconds']:.1f} s, (deg, cm) {errors}",
                        flush=True,
                    )
                rows = summarise(trials)
                load = [load[0], load_average()]
                header = (
                    f"{command}\n\n{time.strftime('%Y-%m-%d')}, {head}, "
                    f"load average (1, 5, 15 min) at the start {load[0]}, now {load[1]}"
                )
                (args.out / "exact_truth.json").write_text(
                    json.dumps(
                        {
                            "command": command,
                            "commit": head,
                            "load": load,
                            "table": rows,
                            "trials": trials,
                        },
                        indent=1,
                    )
                )
                (args.out / "exact_truth.md").write_text(f"{header}\n\n{markdown(rows)}\n")
    print(markdown(summarise(trials)))
    print(f"wrote {args.out}/exact_truth.md, exact_truth.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
