"""Table 7: multi-camera calibration (build_map) on 5-view sets, against ground truth.

    python -m experiments.paper.table7_multicamera --seeds 5 --out results/table7
    python -m experiments.paper.table7_multicamera --smoke --out /tmp/t7   # synthetic, 3 cameras

Sets: the 7-Scenes RedKitchen 5-view set (multiview_set.txt, the frame clouds) and the 5 slambook
views (RGB-D, depth cut at 6 m). For every seed, each view is moved by its own random rigid
transform G_i (uniform rotation, translation uniform in +-1 m per axis) and the camera order is
shuffled, so nothing depends on the initial poses or the order. The reference is build_map's
``reference="largest"`` (the first camera, in shuffled order, of the largest connected group;
``--reference 0`` takes the first shuffled camera whatever it overlaps). A recovered pose ``X_ref
= T X_i`` between the views' own frames is ``inv(G_ref) @ pose @ G_i``, scored against
``inv(P_ref) @ P_i``: rotation error after SO(3) projection, translation error, and ADD (the mean
distance of the view's points moved by both).

Methods: GNG maps + RANSAC with the paper's greedy merging; the same with the pose-graph
refinement (one run gives both); GNG maps + FGR (greedy, same maps); voxel-only (the voxel
clouds themselves, greedy + RANSAC). "GT floor" is no method: the dense refinement started at
the ground truth (``ground_truth_floor``), the error the imperfect ground truth alone accounts
for. Times are wall seconds of the whole build_map (fits
included; the FGR row reuses the maps, so its fit time is added from the GNG run).
Writes table7.md, table7.json and merged.png (the 7-Scenes pose-graph result of the first seed).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import threading
import time
from pathlib import Path

import numpy as np

import jaxgng
from experiments._shared import EXPERIMENTS
from experiments._shared.poses import add_error, pose_errors, random_rigid
from experiments._shared.results import load_average, provenance, replace_section
from jaxgng._util.geometry import voxel
from jaxgng.calibration.build import MapOptions, build_map, cycle_joint_poses, cycle_pose_graph
from jaxgng.calibration.joint import Overlap, joint_refine
from jaxgng.calibration.pairs import DefaultRegister
from jaxgng.calibration.posegraph import refine_dense

SET_7SCENES, SET_SLAMBOOK, SET_SYNTHETIC = "7scenes_redkitchen", "slambook", "synthetic"
GREEDY = "GNG + RANSAC, greedy (paper; colour-gated score)"
JOINT = "GNG + RANSAC, cycles + joint dense refinement"
VERIFIED = "GNG + RANSAC + plane search, verified placement + joint refinement (default)"
TRUTH = "the ground-truth poses themselves (no method)"


class CachedRegister:
    """``register_fn`` that remembers its results: the same pair with the same seed is the same
    registration (bit for bit), so a second ``build_map`` on the same maps need not rerun it.
    Its time then counts only the pairs it runs anew (the table says so)."""

    def __init__(self, register_fn):
        self.register_fn, self.results = register_fn, {}
        self.lock = threading.Lock()

    def __call__(self, source, target, seed):
        key = (
            hashlib.sha1(source.tobytes()).hexdigest(),
            hashlib.sha1(target.tobytes()).hexdigest(),
            int(seed),
        )
        with self.lock:
            if key in self.results:
                return self.results[key]
        result = self.register_fn(source, target, seed)
        with self.lock:
            self.results[key] = result
        return result


def moved(points, transform):
    out = np.asarray(points, np.float32).copy()
    out[:, :3] = points[:, :3] @ transform[:3, :3].T + transform[:3, 3]
    return out


def load_sets(args) -> list[dict]:
    """Each set: name, clouds (own camera frames), poses (camera-to-world), up (world)."""
    if args.smoke:
        from jaxgng.scenes.synthetic import demo_scene

        scene = demo_scene(n_cameras=3, seed=0)
        return [
            {
                "name": SET_SYNTHETIC,
                "views": ["0", "1", "2"],
                "clouds": scene["clouds"],
                "poses": scene["poses"],
            }
        ]
    from jaxgng._util.data import require_data_dir
    from jaxgng.io import (
        SLAMBOOK_INTRINSICS,
        read_cloud,
        read_pose,
        read_rgbd_frame,
        read_slambook_poses,
    )

    data = require_data_dir()
    sets = []
    if SET_7SCENES in args.sets:
        root = data / "7scenes_redkitchen"
        lines = [
            ln
            for ln in (root / "multiview_set.txt").read_text().splitlines()
            if ln.strip() and not ln.startswith("#")
        ]
        frames = [int(v) for v in lines[0].split()]
        clouds = [
            read_cloud(data / "clouds" / "7scenes_redkitchen" / f"frame-{f:06d}.ply")
            for f in frames
        ]
        poses = [read_pose(root / "frames" / f"frame-{f:06d}.pose.txt") for f in frames]
        sets.append(
            {
                "name": SET_7SCENES,
                "views": [str(f) for f in frames],
                "clouds": clouds,
                "poses": poses,
            }
        )
    if SET_SLAMBOOK in args.sets:
        root = data / "slambook_joinmap"
        clouds = [
            read_rgbd_frame(
                root / "color" / f"{i}.png",
                root / "depth" / f"{i}.pgm",
                SLAMBOOK_INTRINSICS,
                depth_scale=1000.0,
                depth_max=6.0,
            )
            for i in range(1, 6)
        ]
        poses = read_slambook_poses(root / "pose.txt")
        sets.append(
            {
                "name": SET_SLAMBOOK,
                "views": [str(i) for i in range(1, 6)],
                "clouds": clouds,
                "poses": poses,
            }
        )
    return sets


class Alignment:
    """How well poses align the clouds themselves, without the ground truth: the fraction of
    each placed camera's points (a <= 20,000-point subsample of its 0.02 m cloud) with a point
    of another placed camera within ``distance``, averaged over the placed cameras
    (``jaxgng.calibration.joint.Overlap``). The ground-truth poses get the same measure, so the
    table shows when a method's poses fit the data better than the ground truth does
    (docs/multiview.md, "How good the ground truth is")."""

    def __init__(self, fine, distance=0.01, max_points=20000):
        self.overlap = Overlap(fine, distance=distance, max_points=max_points)

    def __call__(self, poses):
        fractions = [f for f in self.overlap(poses) if f is not None]
        return float(np.mean(fractions)) if fractions else None


def score(result_poses, order, moves, truths, clouds, seconds, reference=0, alignment=None):
    """Per camera errors of one run, in the views' own frames.

    ``reference`` is the input position whose frame the poses are in (``result.reference``);
    every other camera is scored relative to it. ``alignment`` (an ``Alignment``) adds the
    poses' overlap at 1 cm.
    """
    ref = order[reference]
    rows = []
    for k, view in enumerate(order):
        if k == reference:
            continue
        truth = np.linalg.inv(truths[ref]) @ truths[view]
        pose = result_poses[k]
        if pose is None:
            rows.append({"view": int(view), "connected": False})
            continue
        estimate = np.linalg.inv(moves[ref]) @ pose @ moves[view]
        angle, shift = pose_errors(estimate, truth)
        sample = clouds[view][:: max(1, len(clouds[view]) // 5000)]
        rows.append(
            {
                "view": int(view),
                "connected": True,
                "rotation_deg": angle,
                "translation_m": shift,
                "add_m": add_error(sample, estimate, truth),
            }
        )
    overlap = None if alignment is None else alignment(result_poses)
    return {"cameras": rows, "seconds": seconds, "reference_view": int(ref), "overlap": overlap}


def score_in(trial, poses, seconds, reference):
    """``score`` with one trial's ``(order, moves, truths, clouds, alignment)``."""
    order, moves, truths, clouds, alignment = trial
    return score(poses, order, moves, truths, clouds, seconds, reference, alignment)


def ground_truth_floor(inputs, order, moves, truths, reference, size=0.02, joint=None):
    """The poses a dense refinement reaches when started at the ground truth.

    ``refine_dense`` (Colored ICP of each camera's ``size`` cloud against all the others), or
    with ``joint`` (a ``JointConfig``) the joint refinement, from the true poses: how far the
    clouds' own best alignment sits from the imperfect ground truth, i.e. the part of the error
    no registration can remove.
    """
    from jaxgng.registration import voxel_downsample

    ref = order[reference]
    poses = [
        moves[ref] @ np.linalg.inv(truths[ref]) @ truths[view] @ np.linalg.inv(moves[view])
        for view in order
    ]
    fine = [voxel_downsample(cloud, size) for cloud in inputs]
    if joint is not None:
        return joint_refine(fine, poses, reference=reference, config=joint).poses
    return refine_dense(fine, poses, reference=reference)


def write_tables(args, trials, final=False):
    """table7.md / table7.json from the trials so far (rewritten after every run)."""
    table = summarise(trials)
    text = markdown(table)
    command = (
        "python -m experiments.paper.table7_multicamera "
        + ("--smoke" if args.smoke else f"--seeds {args.seeds} --sets {' '.join(args.sets)}")
        + f" --reference {args.reference}"
    )
    status = "" if final else " (partial: still running)"
    (args.out / "table7.md").write_text(f"{command}{status}\n\n{text}\n")
    payload = {"command": command, "final": final, "table": table, "trials": trials}
    (args.out / "table7.json").write_text(json.dumps(payload, indent=1))
    return text


def run(args):
    config = (
        jaxgng.GNGConfig(max_nodes=400, n_starts=20, n_phases=5)
        if args.smoke
        else jaxgng.GNGConfig()
    )
    trials = []
    pictures = {}
    sets = load_sets(args)
    # seeds outside, sets inside: a run cut short still has every set's first seeds
    for seed, data_set in [(seed, data_set) for seed in range(args.seeds) for data_set in sets]:
        clouds, truths = data_set["clouds"], data_set["poses"]
        n = len(clouds)
        rng = np.random.default_rng([seed, n])
        moves = [random_rigid(rng) for _ in range(n)]
        order = [int(i) for i in rng.permutation(n)]
        inputs = [moved(clouds[i], moves[i]) for i in order]
        tag = f"{data_set['name']} seed {seed}"

        # one registration cache per trial: the paper-score run below repeats the same pairs
        register_fn = CachedRegister(DefaultRegister("ransac"))
        start = time.perf_counter()
        gng = build_map(
            inputs,
            seed=seed,
            config=config,
            refine="posegraph",
            reference=args.reference,
            register_fn=register_fn,
        )
        # the per-camera report (overlap on the dense clouds) is not part of either method
        total = time.perf_counter() - start - gng.seconds["report"]
        ref = gng.reference
        greedy_seconds = total - gng.seconds.get("posegraph", 0.0)
        options = MapOptions(config=config)
        fine = [voxel(voxel(cloud, options.voxel_size), options.fine_voxel) for cloud in inputs]
        alignment = Alignment(fine)

        scored = functools.partial(score_in, (order, moves, truths, clouds, alignment))

        true_poses = [
            moves[order[ref]]
            @ np.linalg.inv(truths[order[ref]])
            @ truths[v]
            @ np.linalg.inv(moves[v])
            for v in order
        ]
        runs = {
            GREEDY: scored(gng.greedy_poses, greedy_seconds, ref),
            "GNG + RANSAC, pose graph": scored(gng.poses, total, ref),
        }
        # the default: the same maps, its own pair candidates, each camera's centre given (the
        # clouds were moved out of their camera frames)
        start = time.perf_counter()
        verified = build_map(
            inputs,
            seed=seed,
            config=config,
            maps=gng.maps,
            reference=args.reference,
            viewpoints=[moves[i][:3, 3] for i in order],
        )
        runs[VERIFIED] = scored(
            verified.poses,
            time.perf_counter() - start + gng.seconds["fit"],
            verified.reference,
        )
        runs[VERIFIED]["status"] = [row["status"] for row in verified.cameras]
        runs[VERIFIED]["reasons"] = [row["reason"] for row in verified.cameras]
        # the new default (refine="joint") from the same registrations: cycles, then joint
        stages = {}
        start = time.perf_counter()
        cycles, joint = cycle_joint_poses(fine, gng.pairs, ref, options, stages)
        joint_seconds = greedy_seconds + time.perf_counter() - start
        runs["GNG + RANSAC, cycles (no dense refinement)"] = scored(
            cycles.poses, greedy_seconds + stages["cycles"], ref
        )
        runs[JOINT] = scored(joint.poses, joint_seconds, ref)
        start = time.perf_counter()
        graph = cycle_pose_graph(cycles.poses, gng.pairs, [m for m, _ in gng.maps], ref, options)
        runs["GNG + RANSAC, cycles + pose graph"] = scored(
            graph,
            greedy_seconds + stages["cycles"] + time.perf_counter() - start,
            ref,
        )
        runs[JOINT]["cameras_report"] = {
            "overlap": joint.overlap,
            "residual_m": joint.residual,
            "confirmed": cycles.confirmed,
        }
        if not args.skip_paper_score:
            # issue 12 item 7: the paper ranks matches by RANSAC fitness
            paper = build_map(
                inputs,
                seed=seed,
                options=MapOptions.paper(config=config, score="ransac_fitness"),
                maps=gng.maps,
                reference=args.reference,
                register_fn=register_fn,
            )
            runs["GNG + RANSAC, greedy, RANSAC-fitness score (paper's rule)"] = scored(
                paper.greedy_poses,
                greedy_seconds,  # its cached pairs are not rerun: the greedy run's cost
                paper.reference,
            )
        if not args.skip_final_icp:
            start = time.perf_counter()
            polished = refine_dense(fine, gng.greedy_poses, reference=ref)
            runs["GNG + RANSAC, greedy + final_icp"] = scored(
                polished,
                greedy_seconds + time.perf_counter() - start,
                ref,
            )
        start = time.perf_counter()
        runs[TRUTH] = scored(true_poses, 0.0, ref)
        floor = ground_truth_floor(inputs, order, moves, truths, ref)
        runs["GT floor: dense ICP from the truth"] = scored(floor, time.perf_counter() - start, ref)
        start = time.perf_counter()
        floor = ground_truth_floor(inputs, order, moves, truths, ref, joint=options.joint)
        runs["GT floor: joint refinement from the truth"] = scored(
            floor, time.perf_counter() - start, ref
        )
        pictures.setdefault(data_set["name"], gng)
        if not args.skip_baselines:
            start = time.perf_counter()
            fgr = build_map(
                inputs,
                seed=seed,
                options=MapOptions.fgr_baseline(config=config),
                maps=gng.maps,
                reference=args.reference,
            )
            runs["GNG + FGR, greedy"] = scored(
                fgr.poses,
                time.perf_counter() - start + gng.seconds["fit"],
                fgr.reference,
            )
            start = time.perf_counter()
            baseline = build_map(
                inputs,
                seed=seed,
                options=MapOptions.voxel_baseline(args.baseline_voxel),
                reference=args.reference,
            )
            runs[f"voxel {args.baseline_voxel:g} m + RANSAC, greedy"] = scored(
                baseline.poses,
                time.perf_counter() - start,
                baseline.reference,
            )
        for method, trial in runs.items():
            trial.update({"set": data_set["name"], "seed": seed, "method": method, "order": order})
            trials.append(trial)
            errors = [
                (round(c["rotation_deg"], 2), round(100 * c["translation_m"], 1))
                if c["connected"]
                else None
                for c in trial["cameras"]
            ]
            print(f"{tag} | {method}: {trial['seconds']:.1f} s, (deg, cm) {errors}", flush=True)
        write_tables(args, trials)
    return trials, pictures


def summarise(trials):
    table = []
    keys = []
    for trial in trials:
        key = (trial["set"], trial["method"])
        if key not in keys:
            keys.append(key)
    for key in keys:
        group = [t for t in trials if (t["set"], t["method"]) == key]
        cams = [c for t in group for c in t["cameras"]]
        placed = [c for c in cams if c["connected"]]
        rot = np.array([c["rotation_deg"] for c in placed])
        tra = np.array([c["translation_m"] for c in placed])
        add = np.array([c["add_m"] for c in placed])

        def within(deg, metres, rot=rot, tra=tra):
            return int(np.sum((rot <= deg) & (tra <= metres)))

        table.append(
            {
                "set": key[0],
                "method": key[1],
                "runs": len(group),
                "cameras": len(cams),
                "placed": len(placed),
                "within_15deg_30cm": within(15, 0.30),
                "within_5deg_5cm": within(5, 0.05),
                "median_rotation_deg": float(np.median(rot)) if placed else None,
                "median_translation_m": float(np.median(tra)) if placed else None,
                "max_rotation_deg": float(rot.max()) if placed else None,
                "max_translation_m": float(tra.max()) if placed else None,
                "mean_add_m": float(add.mean()) if placed else None,
                "mean_overlap_1cm": _mean_or_none([t.get("overlap") for t in group]),
                "mean_seconds": float(np.mean([t["seconds"] for t in group])),
                "std_seconds": float(np.std([t["seconds"] for t in group])),
            }
        )
    return table


def _mean_or_none(values):
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def markdown(table):
    def f(value, scale=1.0, digits=2):
        return "-" if value is None else f"{value * scale:.{digits}f}"

    lines = [
        "| set | method | placed | within 15°/30 cm | within 5°/5 cm | median rot (°) | "
        "median trans (cm) | max rot (°) | max trans (cm) | mean ADD (cm) | overlap at 1 cm | "
        "time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in table:
        lines.append(
            f"| {row['set']} | {row['method']} | {row['placed']}/{row['cameras']} | "
            f"{row['within_15deg_30cm']}/{row['cameras']} | "
            f"{row['within_5deg_5cm']}/{row['cameras']} | {f(row['median_rotation_deg'])} | "
            f"{f(row['median_translation_m'], 100, 1)} | {f(row['max_rotation_deg'])} | "
            f"{f(row['max_translation_m'], 100, 1)} | {f(row['mean_add_m'], 100, 1)} | "
            f"{f(row.get('mean_overlap_1cm'), 1, 3)} | "
            f"{row['mean_seconds']:.1f} ± {row['std_seconds']:.1f} |"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("results/table7"))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument(
        "--sets",
        nargs="+",
        default=[SET_7SCENES, SET_SLAMBOOK],
        choices=[SET_7SCENES, SET_SLAMBOOK],
    )
    parser.add_argument(
        "--baseline-voxel",
        type=float,
        default=0.03,
        help="voxel edge of the voxel-only baseline (metres)",
    )
    parser.add_argument(
        "--reference",
        type=lambda text: text if text == "largest" else int(text),
        default="largest",
        help="build_map's reference camera: 'largest' (default: the lowest camera of the "
        "largest connected group) or an input index (0: the first shuffled camera)",
    )
    parser.add_argument("--skip-baselines", action="store_true", help="no FGR / voxel rows")
    parser.add_argument(
        "--skip-paper-score", action="store_true", help="no greedy run ranked by RANSAC fitness"
    )
    parser.add_argument("--skip-final-icp", action="store_true", help="no greedy + final_icp row")
    parser.add_argument("--smoke", action="store_true", help="3 synthetic cameras, 1 seed")
    parser.add_argument(
        "--results-md",
        type=Path,
        default=EXPERIMENTS / "RESULTS.md",
        help="the section of this file between <!-- table7 --> markers is replaced (not --smoke)",
    )
    args = parser.parse_args(argv)
    started, load_at_start = time.perf_counter(), load_average()
    if args.smoke:
        args.seeds = 1
        args.baseline_voxel = max(args.baseline_voxel, 0.05)
    args.out.mkdir(parents=True, exist_ok=True)
    trials, pictures = run(args)
    text = write_tables(args, trials, final=True)
    print(text)
    if not args.smoke:
        command = json.loads((args.out / "table7.json").read_text())["command"]
        ran = provenance(command, load_at_start, time.perf_counter() - started)
        title = "## Table 7: multi-camera calibration (errors to ground truth per camera)"
        replace_section(args.results_md, "table7", f"{title}\n\n{ran}\n\n{text}\n")
    from jaxgng.viz.render import render_clouds

    name, result = next(iter(pictures.items()))
    clouds = [
        moved(result.maps[c][0], pose) for c, pose in enumerate(result.poses) if pose is not None
    ]
    render_clouds(args.out / "merged.png", clouds, title=f"{name}: merged maps (pose graph)")
    print(f"wrote {args.out}/table7.md, table7.json, merged.png")


if __name__ == "__main__":
    main()
