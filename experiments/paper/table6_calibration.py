"""Table 6: one-to-one camera calibration on GNG maps vs voxel-only and FGR, against ground truth.

    python -m experiments.paper.table6_calibration --seeds 5 --out results/table6
    python -m experiments.paper.table6_calibration --smoke --out /tmp/t6   # seconds, synthetic pair

For every pair (the six 7-Scenes pairs of pairs_gt.log and the SUN3D fragment pair) and seed,
the source is first moved by a random rigid transform P (uniform rotation, translation up to
1 m), so nothing depends on the initial pose. Single depth frames (the 7-Scenes clouds) first go
through Open3D's statistical outlier removal, which drops their flying pixels (``--outlier-filter``;
the fused SUN3D fragments are left as they are). Errors are those of ``estimate @ P`` against the
ground truth, i.e. in the source camera's own frame (3DMatch convention). ADD is the mean distance
between the source voxel points moved by the estimate and by the ground truth. "GT floor" is the
ADD of the same refinement started at the ground truth: the part of ADD that the imperfect
KinectFusion ground truth accounts for. Writes a markdown table (table6.md), JSON (table6.json)
and one PNG per pair (pair_<source>_<target>.png, the GNG-RANSAC result for the first seed).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import jaxgng
from experiments._shared import EXPERIMENTS
from experiments._shared.poses import add_error, pose_errors
from experiments._shared.results import load_average, provenance, replace_section
from jaxgng import registration as reg
from jaxgng._util.data import require_data_dir
from jaxgng.io import read_cloud, write_json
from jaxgng.scenes.synthetic import room_cloud

METHODS = {
    # name: (point set, global method)
    "GNG + RANSAC": ("gng", "ransac"),
    "GNG + Open3D RANSAC": ("gng", "open3d_ransac"),
    "GNG + FGR": ("gng", "fgr"),
    "voxel 0.01 + RANSAC": ("voxel", "ransac"),
    "voxel ~map size + RANSAC": ("voxel_matched", "ransac"),
}
VOXEL_MAX_POINTS = 100_000  # the 0.01 m voxel-only baseline is skipped above this (SUN3D)


def read_pairs(path: Path) -> list[tuple[int, int, np.ndarray]]:
    """(source id, target id, f64[4, 4] source -> target) blocks of a 3DMatch-style .log file."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    pairs = []
    for i in range(0, len(rows), 5):
        matrix = np.array([[float(v) for v in row] for row in rows[i + 1 : i + 5]])
        pairs.append((int(rows[i][0]), int(rows[i][1]), matrix))
    return pairs


def random_rigid(rng: np.random.Generator, max_translation: float = 1.0) -> np.ndarray:
    """A 4x4 rigid transform: uniform rotation (unit quaternion), translation of length <= 1 m."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    direction = rng.normal(size=3)
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = direction / np.linalg.norm(direction) * rng.uniform(0.0, max_translation)
    return transform


def voxel_size_for(points: np.ndarray, n_points: int) -> float:
    """A voxel size whose downsampled cloud holds about ``n_points`` points (bisection)."""
    low, high = 0.005, 0.5
    for _ in range(14):
        middle = np.sqrt(low * high)
        if len(reg.voxel_downsample(points, middle)) > n_points:
            low = middle
        else:
            high = middle
    return float(np.sqrt(low * high))


def load_scenes(args) -> list[dict]:
    """The pairs to register: dicts with names, voxel clouds (source / target) and GT."""
    if args.smoke:
        room = room_cloud(4_000, seed=1)
        other = room_cloud(4_000, seed=2)
        truth = random_rigid(np.random.default_rng(7), 0.5)
        target = reg.transform_points(other, truth).astype(np.float32)
        centre = np.array([2.0, 1.5, 1.2])  # a sensor inside the room, in the source frame
        return [
            dict(
                name="room -> moved room", source=room, target=target, truth=truth, viewpoint=centre
            )
        ]
    data = require_data_dir()
    clouds = data / "clouds"
    scenes = []
    for a, b, truth in read_pairs(data / "7scenes_redkitchen" / "pairs_gt.log"):
        scenes.append(
            dict(
                name=f"{a} -> {b}",
                source=clouds / "7scenes_redkitchen" / f"frame-{a:06d}.ply",
                target=clouds / "7scenes_redkitchen" / f"frame-{b:06d}.ply",
                truth=truth,
                kitchen=True,
                single_frame=True,  # one raw depth frame: flying pixels at depth edges
            )
        )
    if not args.no_sun3d:
        (a, b, truth), *_ = read_pairs(data / "sun3d_studyroom" / "fragments_gt.log")
        scenes.append(
            dict(
                name=f"SUN3D fragment {a} -> {b}",
                source=clouds / "sun3d_studyroom" / f"fragment-{a}.ply",
                target=clouds / "sun3d_studyroom" / f"fragment-{b}.ply",
                truth=truth,
                kitchen=False,
            )
        )
    if args.match:
        scenes = [scene for scene in scenes if args.match in scene["name"]]
    return scenes[: args.pairs] if args.pairs else scenes


def filters_outliers(scene: dict, mode: str) -> bool:
    """Whether ``--outlier-filter mode`` cleans this scene's clouds before the voxel grid.

    ``"frames"`` (the default) cleans single raw depth frames (7-Scenes), whose depth edges
    leave flying pixels; fused fragments (SUN3D, TSDF-averaged) are left as they are.
    """
    return mode == "all" or (mode == "frames" and scene.get("single_frame", False))


class Maps:
    """Voxel clouds and GNG maps, each frame downsampled once and fitted once per seed."""

    def __init__(self, config):
        self.config = config
        self.voxels: dict = {}
        self.maps: dict = {}
        self.fit_seconds: dict = {}

    def voxel(self, source, clean: bool = False) -> np.ndarray:
        """The 0.01 m voxel cloud, after Open3D's statistical outlier removal when ``clean``."""
        key = (str(source), clean)
        if key not in self.voxels:
            cloud = read_cloud(source) if isinstance(source, Path) else np.asarray(source)
            if clean:
                cloud = reg.remove_outliers(cloud)
            self.voxels[key] = reg.voxel_downsample(cloud, 0.01)
        return self.voxels[key]

    def nodes(self, source, seed: int, clean: bool = False) -> np.ndarray:
        key = (str(source), seed, clean)
        if key not in self.maps:
            start = time.perf_counter()
            state = jaxgng.fit(self.voxel(source, clean), seed=seed, config=self.config)
            nodes, _ = jaxgng.export_graph(state)
            self.fit_seconds[key] = time.perf_counter() - start
            self.maps[key] = np.asarray(nodes)
        return self.maps[key]


def run(args) -> list[dict]:
    config = (
        jaxgng.GNGConfig(max_nodes=300, n_starts=10, max_epochs=4)
        if args.smoke
        else jaxgng.GNGConfig()
    )
    maps = Maps(config)
    methods = [m for m in METHODS if not args.methods or m in args.methods]
    trials = []
    for scene in load_scenes(args):
        for seed in range(args.seeds):
            move = random_rigid(np.random.default_rng(1000 + seed))
            # the sensor sits at the origin of its camera frame (or where the scene says)
            camera = np.asarray(scene.get("viewpoint", np.zeros(3)), np.float64)
            viewpoint = reg.transform_points(camera[None], move)[0]
            target_viewpoint = reg.transform_points(camera[None], scene["truth"])[0]
            if "viewpoint" not in scene:
                target_viewpoint = np.zeros(3)
            clean = filters_outliers(scene, args.outlier_filter)
            voxel_source = maps.voxel(scene["source"], clean)
            voxel_target = maps.voxel(scene["target"], clean)
            gng_source = maps.nodes(scene["source"], seed, clean)
            gng_target = maps.nodes(scene["target"], seed, clean)
            truth = scene["truth"]
            for method in methods:
                kind, global_method = METHODS[method]
                if kind == "gng":
                    source, target = gng_source, gng_target
                elif kind == "voxel":
                    too_big = max(len(voxel_source), len(voxel_target)) > VOXEL_MAX_POINTS
                    if too_big or seed >= args.voxel_seeds:
                        continue
                    source, target = voxel_source, voxel_target
                else:
                    size = voxel_size_for(voxel_source, len(gng_source))
                    source = reg.voxel_downsample(voxel_source, size)
                    target = reg.voxel_downsample(
                        voxel_target, voxel_size_for(voxel_target, len(gng_target))
                    )
                moved = reg.transform_points(source, move).astype(np.float32)
                result = reg.register(
                    moved,
                    target,
                    seed=seed,
                    method=global_method,
                    source_viewpoint=viewpoint,
                    target_viewpoint=target_viewpoint,
                    refinement=args.refinement,
                )
                estimate = result.transform @ move
                rotation_error, translation_error = pose_errors(estimate, truth)
                add = add_error(voxel_source, estimate, truth)
                floor = reg.refine_colored_icp(
                    source,
                    target,
                    truth,
                    distance=result.spacing * reg.ICP_SCALES[-1],
                    source_viewpoint=camera,
                    target_viewpoint=target_viewpoint,
                    refinement=args.refinement,
                )
                trials.append(
                    dict(
                        pair=scene["name"],
                        kitchen=scene.get("kitchen", False),
                        outliers_removed=clean,
                        method=method,
                        seed=seed,
                        points=[len(source), len(target)],
                        rotation_error_deg=rotation_error,
                        translation_error_m=translation_error,
                        add_m=add,
                        gt_floor_add_m=add_error(voxel_source, floor.transform, truth),
                        ok_5deg_5cm=bool(rotation_error < 5 and translation_error < 0.05),
                        ok_15deg_30cm=bool(rotation_error < 15 and translation_error < 0.30),
                        success=result.success,
                        fitness=result.fitness,
                        inlier_rmse_m=result.inlier_rmse,
                        support=result.support,
                        spacing_m=result.spacing,
                        iterations=result.iterations,
                        seconds=result.seconds,
                        transform=estimate,
                    )
                )
                last = trials[-1]
                print(
                    f"{scene['name']:>22} s{seed} {method:<25} rot {rotation_error:6.2f} deg "
                    f"trans {100 * translation_error:6.1f} cm ADD {100 * add:5.1f} cm "
                    f"fit {result.fitness:.2f} verdict {result.success!s:<5} "
                    f"{result.seconds['total']:.2f} s",
                    flush=True,
                )
                if seed == 0 and method == methods[0]:
                    draw_pair(args.out, scene["name"], voxel_source, voxel_target, estimate, last)
    return trials


def draw_pair(out: Path, name: str, source, target, estimate, trial) -> None:
    """Two views (top, front) of the target and the source moved by the estimate."""
    rng = np.random.default_rng(0)
    moved = reg.transform_points(source[rng.permutation(len(source))[:15_000]], estimate)
    target = target[rng.permutation(len(target))[:15_000]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    for ax, (i, j, title) in zip(axes, [(0, 2, "top (x, z)"), (0, 1, "front (x, y)")]):
        ax.scatter(target[:, i], target[:, j], s=0.3, c="tab:blue", label="target")
        ax.scatter(moved[:, i], moved[:, j], s=0.3, c="tab:orange", label="source (estimate)")
        ax.set_title(title)
        ax.set_aspect("equal")
        if j == 1:
            ax.invert_yaxis()  # camera y points down
    axes[0].legend(markerscale=20, loc="upper right")
    fig.suptitle(
        f"{name}: {trial['method']}, rot {trial['rotation_error_deg']:.1f} deg, trans "
        f"{100 * trial['translation_error_m']:.1f} cm, ADD {100 * trial['add_m']:.1f} cm"
    )
    fig.tight_layout()
    slug = name.replace(" -> ", "_").replace(" ", "_")
    fig.savefig(out / f"pair_{slug}.png", dpi=90)
    plt.close(fig)


def summarise(trials: list[dict], rows) -> list[dict]:
    """One summary dict per (pair group, method)."""
    table = []
    for label, select in rows:
        for method in METHODS:
            chosen = [t for t in trials if t["method"] == method and select(t)]
            if not chosen:
                continue
            ok = [t for t in chosen if t["ok_15deg_30cm"]]
            verdict_right = [t["success"] == t["ok_15deg_30cm"] for t in chosen]
            false_positive = [t["success"] and not t["ok_15deg_30cm"] for t in chosen]
            table.append(
                dict(
                    pairs=label,
                    method=method,
                    trials=len(chosen),
                    points=int(np.median([t["points"][0] for t in chosen])),
                    ok_15deg_30cm=float(np.mean([t["ok_15deg_30cm"] for t in chosen])),
                    ok_5deg_5cm=float(np.mean([t["ok_5deg_5cm"] for t in chosen])),
                    median_add_cm=100 * float(np.median([t["add_m"] for t in ok])) if ok else None,
                    median_gt_floor_cm=100 * float(np.median([t["gt_floor_add_m"] for t in ok]))
                    if ok
                    else None,
                    median_rotation_deg=float(np.median([t["rotation_error_deg"] for t in ok]))
                    if ok
                    else None,
                    median_translation_cm=100
                    * float(np.median([t["translation_error_m"] for t in ok]))
                    if ok
                    else None,
                    fitness=float(np.median([t["fitness"] for t in chosen])),
                    rmse_cm=100 * float(np.median([t["inlier_rmse_m"] for t in chosen])),
                    verdict_agrees=float(np.mean(verdict_right)),
                    false_successes=int(np.sum(false_positive)),
                    seconds={
                        stage: float(np.median([t["seconds"][stage] for t in chosen]))
                        for stage in chosen[0]["seconds"]
                    },
                )
            )
    return table


def markdown(table: list[dict]) -> str:
    def cm(value):
        return "-" if value is None else f"{value:.1f}"

    lines = [
        "| pairs | method | trials | points | ok 15°/30 cm | ok 5°/5 cm | median ADD (cm) "
        "| GT floor (cm) | rot (°) | trans (cm) | fitness | RMSE (cm) | verdict right "
        "| false success | features (s) | global (s) | refine (s) | total (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in table:
        s = row["seconds"]
        lines.append(
            f"| {row['pairs']} | {row['method']} | {row['trials']} | {row['points']} "
            f"| {100 * row['ok_15deg_30cm']:.0f}% | {100 * row['ok_5deg_5cm']:.0f}% "
            f"| {cm(row['median_add_cm'])} | {cm(row['median_gt_floor_cm'])} "
            f"| {cm(row['median_rotation_deg'])} | {cm(row['median_translation_cm'])} "
            f"| {row['fitness']:.2f} | {row['rmse_cm']:.1f} | {100 * row['verdict_agrees']:.0f}% "
            f"| {row['false_successes']} | {s['features']:.2f} | {s['global']:.2f} "
            f"| {s['refine']:.2f} | {s['total']:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}",
        description=__doc__,
        formatter_class=argparse.RawTextHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("results/table6"))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--pairs", type=int, default=0, help="only the first N pairs (0: all)")
    parser.add_argument("--match", default="", help="only pairs whose name holds this text")
    parser.add_argument("--methods", nargs="*", choices=list(METHODS), default=None)
    parser.add_argument("--no-sun3d", action="store_true", help="skip the SUN3D fragment pair")
    parser.add_argument(
        "--outlier-filter",
        choices=["frames", "none", "all"],
        default="frames",
        help="statistical outlier removal (20 neighbours, 2 sigma) before the voxel grid and the "
        "map: on single depth frames (7-Scenes; default), on no cloud, or on all (SUN3D too)",
    )
    parser.add_argument(
        "--voxel-seeds",
        type=int,
        default=1,
        help="seeds for the slow 0.01 m voxel-only baseline (about 1-2 min per trial here)",
    )
    parser.add_argument(
        "--refinement",
        choices=list(reg.REFINEMENTS),
        default=reg.REFINEMENT,
        help="the local stage after the global one, for every method (and the GT floor)",
    )
    parser.add_argument("--smoke", action="store_true", help="a synthetic pair, 1 seed, seconds")
    parser.add_argument(
        "--results-md",
        type=Path,
        default=EXPERIMENTS / "RESULTS.md",
        help="the section of this file between <!-- table6 --> markers is replaced (not --smoke)",
    )
    args = parser.parse_args(argv)
    if args.smoke:
        args.seeds = 1
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    start, load_at_start = time.perf_counter(), load_average()
    trials = run(args)
    if args.smoke:
        rows = [("synthetic", lambda t: True)]
    else:
        kitchen_pairs = len({t["pair"] for t in trials if t["kitchen"]})
        rows = [(f"7-Scenes, {kitchen_pairs} pairs", lambda t: t["kitchen"])]
        rows += [
            (name, lambda t, n=name: t["pair"] == n)
            for name in dict.fromkeys(t["pair"] for t in trials)
        ]
    table = summarise(trials, rows)
    text = markdown(table)
    print(text)
    (args.out / "table6.md").write_text(text + "\n")
    write_json(
        args.out / "table6.json",
        dict(
            command="python -m experiments.paper.table6_calibration "
            + ("--smoke" if args.smoke else f"--seeds {args.seeds}"),
            outlier_filter=args.outlier_filter,
            refinement=args.refinement,
            seconds=time.perf_counter() - start,
            summary=table,
            trials=trials,
        ),
        overwrite=True,
    )
    if not args.smoke:
        command = "python -m experiments.paper.table6_calibration " + " ".join(sys.argv[1:])
        ran = provenance(command.strip(), load_at_start, time.perf_counter() - start)
        title = "## Table 6: pairwise calibration (rotation / translation error to ground truth)"
        replace_section(args.results_md, "table6", f"{title}\n\n{ran}\n\n{text}\n")
    print(f"wrote {args.out / 'table6.md'} and table6.json")


if __name__ == "__main__":
    main()
