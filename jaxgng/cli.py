"""The ``jaxgng`` command line: fit, register, calibrate, demo.

Every command checks its arguments and output paths before any work, shows progress on long
steps (on a terminal), prints a summary (``--json``: one JSON object on stdout, nothing else),
and exits non-zero with a one-line message on any user error: 2 for bad arguments, 1 for
unreadable input, an output that exists without ``--force``, or a failed step, 3 when
``calibrate`` / ``demo`` could not connect every camera. Tracebacks are shown only with
``JAXGNG_DEBUG=1``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from jaxgng.io import CLOUD_SUFFIXES
from jaxgng.multiview import REFINES, MapOptions
from jaxgng.registration import REFINEMENT, REFINEMENTS

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_PARTIAL = 0, 1, 2, 3
MAX_SEED = 2**32 - 1
MAP_SUFFIXES = (".npz",)


class UserError(Exception):
    """A mistake the user can fix; its message says how."""


# --- progress ---------------------------------------------------------------------------------


class Progress:
    """A one-line progress bar on stderr, drawn only on a terminal (and never with --json)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self.stage = None

    def __call__(self, event: dict):
        if not self.enabled:
            return
        stage = event.get("stage", "")
        done, total = event.get("done"), event.get("total")
        if done is None and "phase" in event:  # a fit's per-phase events
            done, total = event.get("phase", 0), event.get("phases", None)
        if stage != self.stage and self.stage is not None:
            sys.stderr.write("\n")
        self.stage = stage
        if total:
            filled = int(30 * done / total)
            bar = "#" * filled + "-" * (30 - filled)
            sys.stderr.write(f"\r{stage:>10} [{bar}] {done}/{total}")
        else:
            sys.stderr.write(f"\r{stage:>10} {event.get('nodes', '')}")
        sys.stderr.flush()

    def close(self):
        if self.enabled and self.stage is not None:
            sys.stderr.write("\n")
            sys.stderr.flush()
        self.stage = None


def _fit_progress(bar: Progress, cfg):
    total = cfg.max_epochs * cfg.n_phases

    def report(event):
        step = (event.get("epoch", 0) - 1) * cfg.n_phases + event.get("phase", 0)
        bar({"stage": "fit", "done": max(0, step), "total": total})

    return report


# --- helpers ----------------------------------------------------------------------------------


def _say(args, *lines):
    if not getattr(args, "json", False):
        for line in lines:
            print(line)


def _existing_file(path: str, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise UserError(f"{what} {path} does not exist")
    if path.is_dir():
        raise UserError(f"{what} {path} is a folder, not a file")
    if not os.access(path, os.R_OK):
        raise UserError(f"{what} {path} is not readable (check its permissions)")
    return path


def _check_outputs(paths, force: bool):
    """Refuse before any work when an output exists (without --force) or cannot be written."""
    for path in paths:
        path = Path(path)
        if path.is_dir():
            raise UserError(f"output {path} is a folder; give a file name")
        if path.exists() and not force:
            raise UserError(f"output {path} exists; pass --force to overwrite it")
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise UserError(f"the folder of output {path} does not exist; create it first")
        if not os.access(parent, os.W_OK):
            raise UserError(f"cannot write into {parent} (check its permissions)")


def _config(args):
    from jaxgng.config import GNGConfig

    try:
        return GNGConfig(max_nodes=args.max_nodes)
    except (ValueError, TypeError) as error:
        raise UserError(f"--max-nodes: {error}") from None


def _read_points(path: Path):
    from jaxgng.io import read_cloud

    if path.suffix.lower() not in CLOUD_SUFFIXES:
        raise UserError(
            f"{path}: unknown cloud format {path.suffix!r}; use one of {', '.join(CLOUD_SUFFIXES)}"
        )
    try:
        cloud = read_cloud(path)
    except (ValueError, OSError, RuntimeError) as error:
        raise UserError(f"cannot read cloud {path}: {error}") from None
    # every later step (fit, quantization error, registration) sees the same finite rows
    finite = np.isfinite(cloud).all(axis=1)
    if not finite.all():
        if not finite.any():
            raise UserError(f"cloud {path}: every point holds NaN or Inf")
        print(
            f"jaxgng: warning: {path}: dropped {int((~finite).sum())} of {len(cloud)} points "
            "holding NaN or Inf",
            file=sys.stderr,
        )
        cloud = cloud[finite]
    return cloud


def _read_map_or_cloud(path: Path):
    """A saved map as ``("map", nodes, edges)``, or a cloud to fit as ``("cloud", cloud, None)``."""
    import jaxgng
    from jaxgng.io import load_map

    if path.suffix.lower() in MAP_SUFFIXES:
        try:
            state = load_map(path)
        except (ValueError, OSError) as error:
            raise UserError(f"cannot read map {path}: {error}") from None
        nodes, edges = jaxgng.export_graph(state)
        return "map", nodes, edges
    return "cloud", _read_points(path), None


def _nodes_of(read, args, bar):
    """The map's nodes, fitting the cloud first when ``read`` is one."""
    import jaxgng

    kind, points, _ = read
    if kind == "map":
        return points
    cfg = _config(args)
    state = jaxgng.fit(points, seed=args.seed, config=cfg, progress=_fit_progress(bar, cfg))
    bar.close()
    return jaxgng.export_graph(state)[0]


def _pose_errors(estimated, truth):
    """Rotation (deg) and translation (m) error of camera -> camera-0 poses against the truth."""
    rows = []
    for c, pose in enumerate(estimated):
        if pose is None:
            rows.append({"camera": c, "connected": False})
            continue
        true = np.linalg.inv(truth[0]) @ truth[c]
        delta = np.linalg.inv(true) @ pose
        u, _, vt = np.linalg.svd(delta[:3, :3])
        rot = u @ vt
        angle = float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1))))
        shift = float(np.linalg.norm(pose[:3, 3] - true[:3, 3]))
        rows.append({"camera": c, "connected": True, "rotation_deg": angle, "translation_m": shift})
    return rows


# --- commands ---------------------------------------------------------------------------------


def command_fit(args) -> int:
    import jaxgng
    from jaxgng.io import export_graph_ply, save_map

    source = _existing_file(args.cloud, "cloud")
    output = Path(args.output)
    if output.suffix.lower() != ".npz":
        raise UserError(f"-o {output}: a map file ends in .npz")
    outputs = [output] + [Path(p) for p in (args.png, args.ply, args.segments) if p]
    if args.png and Path(args.png).suffix.lower() != ".png":
        raise UserError(f"--png {args.png}: give a .png file name")
    if args.ply and Path(args.ply).suffix.lower() != ".ply":
        raise UserError(f"--ply {args.ply}: give a .ply file name")
    if args.segments and Path(args.segments).suffix.lower() not in CLOUD_SUFFIXES:
        raise UserError(
            f"--segments {args.segments}: give a cloud file name ({', '.join(CLOUD_SUFFIXES)})"
        )
    _check_outputs(outputs, args.force)
    cfg = _config(args)
    cloud = _read_points(source)
    bar = Progress(not args.json)
    start = time.perf_counter()
    state, info = jaxgng.fit(
        cloud, seed=args.seed, config=cfg, progress=_fit_progress(bar, cfg), return_info=True
    )
    bar.close()
    seconds = time.perf_counter() - start
    nodes, edges = jaxgng.export_graph(state)
    owner, distance = jaxgng.assign(cloud, nodes)
    qe = float(np.mean(distance, dtype=np.float64))
    labels = jaxgng.clusters(nodes, edges) if args.segments else None
    meta = {"source": str(source), "seed": args.seed, "max_nodes": cfg.max_nodes}
    save_map(output, state, overwrite=args.force, meta=meta)
    if args.ply:
        export_graph_ply(args.ply, nodes, edges, overwrite=args.force)
    if args.segments:
        from jaxgng.io import write_cloud

        # each point takes the segment (connected component) of its nearest node
        colours = jaxgng.segment_colors(labels)
        write_cloud(args.segments, np.hstack([cloud[:, :3], colours[owner]]), overwrite=args.force)
    if args.png:
        from jaxgng.render import render_map

        title = f"{source.name}: {len(nodes)} nodes"
        drawn = nodes
        if labels is not None:  # the nodes drawn in their segment's colour
            drawn = np.hstack([nodes[:, :3], jaxgng.segment_colors(labels)])
            title += f", {labels.max() + 1} segments"
        render_map(args.png, drawn, edges, title=title)
    summary = {
        "command": "fit",
        "cloud": str(source),
        "points": int(len(cloud)),
        "nodes": int(len(nodes)),
        "edges": int(len(edges)),
        "epochs": int(info.epochs),
        "quantization_error_m": float(qe),
        "segments": None if labels is None else int(labels.max() + 1),
        "seconds": seconds,
        "outputs": [str(p) for p in outputs],
    }
    _emit(
        args,
        summary,
        [
            f"{source}: {len(cloud)} points -> {len(nodes)} nodes, {len(edges)} edges "
            f"in {seconds:.1f} s (quantization error {qe * 100:.2f} cm)",
            *[f"wrote {p}" for p in outputs],
        ],
    )
    return EXIT_OK


def command_register(args) -> int:
    from jaxgng.registration import register

    source_path = _existing_file(args.source, "source")
    target_path = _existing_file(args.target, "target")
    # read (and check) both inputs before fitting either, so a bad second input costs no fit
    inputs = [_read_map_or_cloud(source_path), _read_map_or_cloud(target_path)]
    _config(args)  # --max-nodes is checked before any fit too
    widths = [read[1].shape[1] for read in inputs]
    _check_register_pair(widths, source_path, target_path, args.refinement)
    bar = Progress(not args.json)
    source, target = [_nodes_of(read, args, bar) for read in inputs]
    result = register(
        source, target, seed=args.seed, method=args.method, refinement=args.refinement
    )
    summary = {
        "command": "register",
        "source": str(source_path),
        "target": str(target_path),
        "method": args.method,
        "refinement": result.refinement,  # the one that ran (gicp on xyz-only input)
        "transform": np.asarray(result.transform).tolist(),
        "fitness": float(result.fitness),
        "inlier_rmse": float(result.inlier_rmse),
        "success": bool(result.success),
        "seconds": float(result.seconds.get("total", 0.0)),
    }
    matrix = "\n".join("  " + " ".join(f"{v: .6f}" for v in row) for row in result.transform)
    _emit(
        args,
        summary,
        [
            f"{source_path.name} -> {target_path.name}: "
            f"{'success' if result.success else 'FAILED (no reliable overlap)'}, "
            f"fitness {result.fitness:.3f}, inlier RMSE {result.inlier_rmse * 100:.2f} cm",
            "transform (source -> target):",
            matrix,
        ],
    )
    return EXIT_OK if result.success else EXIT_FAILED


def _check_register_pair(widths, source_path: Path, target_path: Path, refinement: str) -> None:
    """Refuse, before the fits, a pair ``register`` cannot take: mixed colour, or Colored ICP
    on xyz-only input (``widths``: the two inputs' feature counts)."""
    from jaxgng.refinement import GEOMETRIC

    if widths[0] != widths[1]:
        raise UserError(
            f"source and target must both have colours or both have none; {source_path.name} "
            f"has {widths[0]} columns, {target_path.name} has {widths[1]}"
        )
    if widths[0] == 3 and refinement not in GEOMETRIC:
        raise UserError(
            f"--refinement {refinement} needs colours, but the inputs are xyz-only; use "
            "--refinement gicp or point_to_plane (or the default, which runs gicp on them)"
        )


def _read_rgbd_views(args):
    from jaxgng.io import Intrinsics, read_rgbd_frame

    if args.intrinsics is None:
        raise UserError("--rgbd needs --intrinsics FILE (a 3x3 camera matrix) or FX,FY,CX,CY")
    parts = args.intrinsics.split(",")
    try:
        if len(parts) == 4:
            intrinsics = Intrinsics(*map(float, parts))
        else:
            intrinsics = Intrinsics.from_file(_existing_file(args.intrinsics, "intrinsics file"))
    except (ValueError, TypeError, OSError) as error:
        raise UserError(f"--intrinsics {args.intrinsics}: {error}") from None
    clouds = []
    for view in args.views:
        folder = Path(view)
        if not folder.is_dir():
            raise UserError(f"--rgbd view {folder} is not a folder (it must hold colour + depth)")
        files = sorted(p for p in folder.iterdir() if p.is_file())
        depth = [p for p in files if "depth" in p.name.lower()]
        color = [p for p in files if ("color" in p.name.lower() or "colour" in p.name.lower())]
        if len(depth) != 1 or len(color) != 1:
            raise UserError(
                f"{folder}: expected exactly one *depth* and one *color* image; found "
                f"{[p.name for p in depth]} and {[p.name for p in color]}"
            )
        try:
            cloud = read_rgbd_frame(
                color[0],
                depth[0],
                intrinsics,
                depth_scale=args.depth_scale,
                depth_max=args.depth_cut,
            )
        except (ValueError, TypeError, OSError) as error:
            raise UserError(f"cannot read RGB-D view {folder}: {error}") from None
        clouds.append(cloud)
    return clouds


def _calibration_outputs(outdir: Path, png: bool):
    names = ["extrinsics.json", "merged_cloud.ply", "merged_map.npz", "merged_map.ply"]
    if png:
        names += ["merged_cloud.png", "merged_map.png", "walkable.png"]
    return [outdir / name for name in names]


def _prepare_outdir(outdir: Path, png: bool, force: bool):
    if outdir.exists() and not outdir.is_dir():
        raise UserError(f"-o {outdir} is a file; give a folder")
    outputs = _calibration_outputs(outdir, png)
    if outdir.is_dir():
        _check_outputs(outputs, force)
    elif not outdir.parent.is_dir() if str(outdir.parent) else False:
        raise UserError(f"the folder above -o {outdir} does not exist; create it first")
    return outputs


def _write_calibration(outdir: Path, result, names, args, extra=None):
    from jaxgng.io import export_graph_ply, save_map, write_cloud, write_json

    outdir.mkdir(parents=True, exist_ok=True)
    walk = None
    try:
        from jaxgng.walkable import walkable_area

        up = extra.get("up") if extra else None
        if len(result.merged_nodes) >= 4:
            walk = walkable_area(result.merged_nodes, result.merged_edges, up=up)
    except (ValueError, RuntimeError) as error:  # a walkable area is a bonus, not a must
        print(f"jaxgng: warning: no walkable area ({error})", file=sys.stderr)
    data = {
        "cameras": [
            {
                "index": c,
                "view": names[c],
                "connected": bool(pose is not None),
                "camera_to_reference": None if pose is None else np.asarray(pose).tolist(),
                # what the pose can be trusted for: overlap, residual, cycle confirmation
                **{
                    key: result.cameras[c][key]
                    for key in ("overlap", "residual_m", "agreeing", "cycle_confirmed")
                    if c < len(result.cameras)
                },
            }
            for c, pose in enumerate(result.poses)
        ],
        "reference": names[result.reference],
        "reference_index": int(result.reference),
        "convention": "X_reference = camera_to_reference @ X_camera (metres)",
        "refine": result.refine,
        "groups": result.groups,
        "seconds": result.seconds,
        "walkable_area_m2": None if walk is None else walk.area,
        **(extra or {}),
    }
    data.pop("up", None)
    write_json(outdir / "extrinsics.json", data, overwrite=True)  # checked before the run
    write_cloud(outdir / "merged_cloud.ply", result.merged_cloud, overwrite=True)
    save_map(outdir / "merged_map.npz", (result.merged_nodes, result.merged_edges), overwrite=True)
    export_graph_ply(
        outdir / "merged_map.ply", result.merged_nodes, result.merged_edges, overwrite=True
    )
    if not args.no_png:
        from jaxgng.render import render_clouds, render_map

        clouds = [
            _moved(result.maps[c][0], pose)
            for c, pose in enumerate(result.poses)
            if pose is not None
        ]
        # draw with the floor's up when one was found (camera 0's -y otherwise)
        view = {} if walk is None or not walk.mask.any() else {"up": walk.up}
        render_clouds(outdir / "merged_cloud.png", clouds, title="calibrated views", **view)
        render_map(
            outdir / "merged_map.png",
            result.merged_nodes,
            result.merged_edges,
            title="merged topological map",
            **view,
        )
        mask = walk.mask if walk is not None else np.zeros(len(result.merged_nodes), bool)
        render_map(
            outdir / "walkable.png",
            result.merged_nodes,
            result.merged_edges,
            highlight=mask,
            title="walkable area",
            **view,
        )
    return data, walk


def _moved(points, pose):
    out = np.asarray(points, np.float32).copy()
    out[:, :3] = points[:, :3] @ pose[:3, :3].T + pose[:3, 3]
    return out


def command_calibrate(args) -> int:
    from jaxgng.multiview import build_map

    if len(args.views) < 2:
        raise UserError("calibrate needs at least two views")
    if isinstance(args.reference, int) and args.reference >= len(args.views):
        raise UserError(
            f"--reference {args.reference}: there are only {len(args.views)} views "
            f"(0..{len(args.views) - 1}), or pass --reference largest"
        )
    outdir = Path(args.output)
    outputs = _prepare_outdir(outdir, not args.no_png, args.force)
    if args.rgbd:
        clouds = _read_rgbd_views(args)
    else:
        clouds = [_read_points(_existing_file(v, "view")) for v in args.views]
    widths = {c.shape[1] for c in clouds}
    if len(widths) > 1:
        raise UserError("views must all have colours or all have none")
    extra = None
    if args.gravity:  # read before the fits: a bad file must not cost them
        from jaxgng.io import read_gravity

        try:
            extra = {"up": -read_gravity(_existing_file(args.gravity, "gravity file"))}
        except ValueError as error:
            raise UserError(f"--gravity: {error}") from None
    bar = Progress(not args.json)
    try:
        result = build_map(
            clouds,
            seed=args.seed,
            config=_config(args),
            refine=args.refine,
            progress=bar,
            reference=args.reference,
            workers=args.workers,
        )
    finally:
        bar.close()
    _write_calibration(outdir, result, [str(v) for v in args.views], args, extra)
    missing = [args.views[c] for c, ok in enumerate(result.connected) if not ok]
    summary = {
        "command": "calibrate",
        **result.summary(),
        "views": list(args.views),
        "outputs": [str(p) for p in outputs],
    }
    lines = [
        f"{len(clouds)} views, {sum(result.connected)} connected, "
        f"{result.seconds['total']:.1f} s ({args.refine})"
    ]
    for view, pose in zip(args.views, result.poses):
        lines.append(f"  {view}: {'NOT CONNECTED' if pose is None else 'ok'}")
    lines.append(f"wrote {outdir}/ ({', '.join(p.name for p in outputs)})")
    _emit(args, summary, lines)
    if missing:
        print(
            f"jaxgng: {len(missing)} view(s) could not be connected: {', '.join(missing)}",
            file=sys.stderr,
        )
        return EXIT_PARTIAL
    return EXIT_OK


def command_demo(args) -> int:
    from jaxgng.multiview import build_map
    from jaxgng.synthetic import demo_scene

    outdir = Path(args.output)
    outputs = _prepare_outdir(outdir, not args.no_png, args.force)
    start = time.perf_counter()
    if not args.json:
        print(f"rendering {args.cameras} virtual RGB-D cameras in a synthetic room ...")
    scene = demo_scene(n_cameras=args.cameras, seed=args.seed)
    bar = Progress(not args.json)
    try:
        result = build_map(
            scene["clouds"],
            seed=args.seed,
            config=_config(args),
            refine=args.refine,
            progress=bar,
            workers=args.workers,
        )
    finally:
        bar.close()
    errors = _pose_errors(result.poses, scene["poses"])
    greedy_errors = _pose_errors(result.greedy_poses, scene["poses"])
    names = [f"camera {c}" for c in range(len(scene["clouds"]))]
    _, walk = _write_calibration(
        outdir,
        result,
        names,
        args,
        # gravity as an IMU would give it, expressed in camera 0's frame
        extra={
            "pose_errors": errors,
            "greedy_pose_errors": greedy_errors,
            "up": np.linalg.inv(scene["poses"][0])[:3, :3] @ scene["up"],
        },
    )
    seconds = time.perf_counter() - start
    summary = {
        "command": "demo",
        **result.summary(),
        "pose_errors": errors,
        "greedy_pose_errors": greedy_errors,
        "walkable_area_m2": None if walk is None else walk.area,
        "free_floor_area_m2": scene["free_floor_area"],
        "seconds_total": seconds,
        "outputs": [str(p) for p in outputs],
    }
    lines = [
        f"{len(names)} cameras, {sum(result.connected)} connected ({args.refine}); "
        f"pose error against the truth (camera -> camera 0):"
    ]
    for row in errors:
        if row["connected"]:
            lines.append(
                f"  camera {row['camera']}: {row['rotation_deg']:.2f} deg, "
                f"{row['translation_m'] * 100:.1f} cm"
            )
        else:
            lines.append(f"  camera {row['camera']}: NOT CONNECTED")
    if walk is not None:
        lines.append(
            f"walkable area {walk.area:.2f} m^2 (free floor {scene['free_floor_area']:.2f}"
            " m^2, part of it out of view)"
        )
    lines.append(f"total {seconds:.1f} s; wrote {outdir}/")
    _emit(args, summary, lines)
    return EXIT_OK if all(result.connected) else EXIT_PARTIAL


def _emit(args, summary, lines):
    if args.json:
        print(json.dumps(summary, default=_jsonable))
    else:
        for line in lines:
            print(line)


def _jsonable(value):
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


# --- the parser -------------------------------------------------------------------------------


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {value}")
    return value


def _seed(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    # a jax.random.key keeps 32 bits of the seed: larger ones would repeat smaller ones
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"seeds are >= 0 and <= {MAX_SEED}, got {value}")
    return value


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _reference(text):
    if text == "largest":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a view index or 'largest', got {text!r}"
        ) from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"view indices are >= 0, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxgng`` argument parser (sub-commands fit, register, calibrate, demo)."""
    parser = argparse.ArgumentParser(
        prog="jaxgng",
        description="Fast MS-DBL-GNG topological maps and multi-camera calibration.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    def workers(p):
        p.add_argument(
            "--workers",
            type=_positive_int,
            default=None,
            help="pairwise registrations run at once (default: one per CPU core; 1: in turn)",
        )

    def common(p, outputs=True):
        p.add_argument(
            "--seed", type=_seed, default=0, help=f"integer seed, 0 to {MAX_SEED} (default 0)"
        )
        p.add_argument(
            "--max-nodes",
            type=_positive_int,
            default=2000,
            help="node capacity of each map (default 2000)",
        )
        p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
        if outputs:
            p.add_argument("--force", action="store_true", help="overwrite existing outputs")

    fit = sub.add_parser("fit", help="fit a topological map to a cloud")
    fit.add_argument("cloud", help="a .ply / .pcd / .xyz cloud")
    fit.add_argument("-o", "--output", required=True, help="the map to write (.npz)")
    fit.add_argument("--png", help="also draw the map into this .png")
    fit.add_argument("--ply", help="also export nodes + edges as this .ply")
    fit.add_argument(
        "--segments", help="also write the cloud coloured by segment (connected component)"
    )
    common(fit)
    fit.set_defaults(handler=command_fit)

    reg = sub.add_parser("register", help="register two clouds or saved maps (source -> target)")
    reg.add_argument("source", help="a cloud (.ply, ...) or a saved map (.npz)")
    reg.add_argument("target", help="a cloud (.ply, ...) or a saved map (.npz)")
    reg.add_argument("--method", choices=("ransac", "open3d_ransac", "fgr"), default="ransac")
    reg.add_argument(
        "--refinement",
        choices=REFINEMENTS,
        default=REFINEMENT,
        help=f"the local stage after the global one (default {REFINEMENT})",
    )
    common(reg, outputs=False)
    reg.set_defaults(handler=command_register)

    cal = sub.add_parser("calibrate", help="calibrate several cameras and merge their views")
    cal.add_argument("views", nargs="+", help="clouds, or with --rgbd folders of colour + depth")
    cal.add_argument("-o", "--output", required=True, help="folder for the results")
    cal.add_argument(
        "--rgbd",
        action="store_true",
        help="views are folders holding one *color* and one *depth* image",
    )
    cal.add_argument("--intrinsics", help="camera-intrinsics.txt, or FX,FY,CX,CY")
    cal.add_argument(
        "--depth-scale",
        type=_positive_float,
        default=1000.0,
        help="raw depth units per metre (default 1000)",
    )
    cal.add_argument(
        "--depth-cut",
        type=_positive_float,
        default=None,
        help="drop depths beyond this many metres",
    )
    cal.add_argument("--gravity", help="a text file with the gravity direction (reference frame)")
    cal.add_argument(
        "--refine",
        choices=REFINES,
        default=MapOptions().refine,
        help=f"{MapOptions().refine} (default); joint: poses that camera cycles confirm, then "
        "all refined at once on the dense clouds; greedy: the paper's merging; posegraph: "
        "greedy, then a pose graph over every accepted registration (docs/multiview.md)",
    )
    cal.add_argument(
        "--reference",
        type=_reference,
        default=0,
        help="the view whose frame the poses are in: an index (default 0, the first view), or "
        "'largest': the first view of the largest connected group",
    )
    cal.add_argument("--no-png", action="store_true", help="skip the pictures")
    workers(cal)
    common(cal)
    cal.set_defaults(handler=command_calibrate)

    demo = sub.add_parser("demo", help="calibrate virtual cameras in a synthetic room")
    demo.add_argument(
        "-o",
        "--output",
        default="jaxgng-demo",
        help="folder for the results (default ./jaxgng-demo)",
    )
    demo.add_argument("--cameras", type=_positive_int, default=4, help="virtual cameras (4)")
    demo.add_argument(
        "--refine",
        choices=REFINES,
        default=MapOptions().refine,
        help=f"as in calibrate (default {MapOptions().refine}): joint, greedy or posegraph",
    )
    demo.add_argument("--no-png", action="store_true", help="skip the pictures")
    workers(demo)
    common(demo)
    demo.set_defaults(handler=command_demo)
    return parser


def main(argv=None) -> int:
    """Run ``jaxgng`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse has printed its usage message
        return EXIT_USAGE if exit_.code not in (0, None) else EXIT_OK
    debug = os.environ.get("JAXGNG_DEBUG", "") not in ("", "0")
    try:
        return args.handler(args)
    except UserError as error:
        print(f"jaxgng {args.command}: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"jaxgng {args.command}: interrupted", file=sys.stderr)
        return 130
    except FileExistsError as error:  # an output appeared after the checks, while this ran
        where = error.filename or "an output"
        print(
            f"jaxgng {args.command}: error: {where} was created by something else while this "
            "command ran; it was left as it is: pass --force to overwrite it",
            file=sys.stderr,
        )
        return EXIT_FAILED
    except (ValueError, TypeError, OSError, ImportError) as error:
        if debug:
            raise
        print(f"jaxgng {args.command}: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as error:  # never a traceback for a user; JAXGNG_DEBUG=1 shows it
        if debug:
            raise
        print(
            f"jaxgng {args.command}: internal error: {type(error).__name__}: {error} "
            "(run with JAXGNG_DEBUG=1 for the traceback, and please report it)",
            file=sys.stderr,
        )
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
