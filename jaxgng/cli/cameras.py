"""``jaxgng calibrate`` and ``jaxgng demo``: several cameras placed in one frame."""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

import numpy as np

import jaxgng.calibration.build
import jaxgng.scenes.synthetic
import jaxgng.viz.render
from jaxgng._util.geometry import move
from jaxgng.analysis.walkable import floor_frame, walkable_area
from jaxgng.cli.common import (
    EXIT_OK,
    EXIT_PARTIAL,
    Progress,
    UserError,
    check_distinct,
    check_interrupt,
    check_outputs,
    check_writable,
    emit,
    existing_file,
    gng_config,
    output_unit,
    pose_errors,
    read_points,
)
from jaxgng.io import (
    Intrinsics,
    export_graph_ply,
    read_depth,
    read_gravity,
    read_rgbd_frame,
    save_map,
    write_cloud,
    write_json,
)
from jaxgng.io.exports import FORMATS, camera_frames, camera_rig, export_paths, write_exports
from jaxgng.io.units import METRES_FROM, UNITS, cloud_extent, guess_units, to_metres


def _read_rgbd_views(args):
    """The views' clouds, and per view its ``Intrinsics`` with the depth image's size."""
    import dataclasses

    if args.intrinsics is None:
        raise UserError("--rgbd needs --intrinsics FILE (a 3x3 camera matrix) or FX,FY,CX,CY")
    parts = args.intrinsics.split(",")
    try:
        if len(parts) == 4:
            intrinsics = Intrinsics(*map(float, parts))
        else:
            intrinsics = Intrinsics.from_file(existing_file(args.intrinsics, "intrinsics file"))
    except (ValueError, TypeError, OSError) as error:
        raise UserError(f"--intrinsics {args.intrinsics}: {error}") from None
    clouds, cameras = [], []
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
            camera = intrinsics
            if camera.width is None or camera.height is None:  # the exports want the size
                height, width = read_depth(depth[0]).shape
                camera = dataclasses.replace(intrinsics, width=width, height=height)
        except (ValueError, TypeError, OSError) as error:
            raise UserError(f"cannot read RGB-D view {folder}: {error}") from None
        clouds.append(cloud)
        cameras.append(camera)
    return clouds, cameras


def _check_units(clouds, views, args):
    """The clouds in metres: ``--units auto`` refuses one whose size says it is not; cm or mm
    convert (and refuse a result too small to be a scene); m takes them as they are."""
    words = {"cm": "centimetres", "mm": "millimetres"}
    out = []
    for view, cloud in zip(views, clouds):
        extent = cloud_extent(cloud)
        if args.units == "auto":
            unit = guess_units(cloud)
            if unit != "m":
                if args.rgbd:
                    raise UserError(
                        f"view {view}: its depths at --depth-scale {args.depth_scale:g} make it "
                        f"{extent:.0f} m across: the depth images are not in the units "
                        f"--depth-scale says; if they hold {words[unit]}, pass --depth-scale "
                        f"{args.depth_scale / UNITS[unit]:g} (raw depth units per metre; "
                        "1000 for millimetres), or --units m if the scene really is that large"
                    )
                raise UserError(
                    f"view {view} spans {extent:.0f} units (1st to 99th percentile): not a scene "
                    f"in metres, which jaxgng expects; it looks like {words[unit]} "
                    f"({extent * UNITS[unit]:.1f} m). Pass --units {unit} to convert it (or "
                    f"--units {'mm' if unit == 'cm' else 'cm'}), or --units m if it really is "
                    f"{extent:.0f} m across"
                )
        elif args.units != "m":
            cloud = to_metres(cloud, args.units)
            if extent * UNITS[args.units] < METRES_FROM:
                raise UserError(
                    f"--units {args.units} makes view {view} {extent * UNITS[args.units]:.4f} m "
                    f"across, too small a scene to calibrate: it is in metres already? Leave "
                    "--units out (auto) or pass --units m"
                )
        out.append(cloud)
    return out


CALIBRATION_FILES = ("extrinsics.json", "merged_cloud.ply", "merged_map.npz", "merged_map.ply")
PICTURES = ("merged_cloud.png", "merged_map.png", "walkable.png", "calibration.png")


def _calibration_outputs(outdir: Path, args):
    names = list(CALIBRATION_FILES) + ([] if args.no_png else list(PICTURES))
    return [outdir / name for name in names] + export_paths(outdir, args.export)


def _earlier_outputs(outdir: Path) -> list[Path]:
    """The files an earlier calibrate / demo wrote into ``outdir`` (found by its
    extrinsics.json), by the names jaxgng gives them; a user's other files are never listed."""
    import json

    known = {*CALIBRATION_FILES, *PICTURES, *(p.name for p in export_paths(outdir, FORMATS))}
    try:
        earlier = json.loads((outdir / "extrinsics.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return []  # no earlier run here (or not one jaxgng can read): nothing is removed
    if not isinstance(earlier, dict) or "convention" not in earlier:
        return []
    listed = earlier.get("outputs")
    names = known if not isinstance(listed, list) else known & {str(n) for n in listed}
    return [outdir / name for name in sorted(names) if (outdir / name).is_file()]


# The per-camera fields of ``MultiViewResult.cameras`` that extrinsics.json keeps.
CAMERA_REPORT = (
    "status",
    "reason",
    "overlap",
    "residual_m",
    "contradiction",
    "agreeing",
    "cycle_confirmed",
    "sees_free_space",
)


def _prepare_outdir(outdir: Path, args):
    """This run's outputs, checked before any work: -o a folder (or one to create, in a folder
    that exists), every output absent or --force, and a folder this process can write into."""
    if outdir.exists() and not outdir.is_dir():
        raise UserError(f"-o {outdir} is a file; give a folder")
    outputs = _calibration_outputs(outdir, args)
    if outdir.is_dir():
        check_outputs(outputs, args.force)
    else:
        parent = outdir.parent if str(outdir.parent) else Path(".")
        if not parent.is_dir():
            raise UserError(f"the folder above -o {outdir} does not exist; create it first")
        check_writable(parent, f"-o {outdir}")
    return outputs


def _frames(bases, args) -> list[str]:
    """Each camera's frame name (``--frame-prefix`` + its name), checked against
    ``--reference-frame`` before any work."""
    try:
        frames = camera_frames(bases, args.frame_prefix)
    except ValueError as error:
        raise UserError(f"--frame-prefix {args.frame_prefix!r}: {error}") from None
    if args.reference_frame in frames:
        raise UserError(
            f"--reference-frame {args.reference_frame} is the frame of camera "
            f"{frames.index(args.reference_frame)}; leave it out to use the reference camera's "
            "frame, or give the parent frame another name"
        )
    return frames


def _write_calibration(
    outdir: Path, result, names, args, *, frames, clouds, intrinsics=None, extra=None
):
    """Write every output of a calibration; returns ``(extrinsics dict, walkable area or None,
    an error message or None)`` (``--world floor`` with no floor found: no exports written)."""
    walk = None
    try:
        up = extra.get("up") if extra else None
        if len(result.merged_nodes) >= 4:
            walk = walkable_area(result.merged_nodes, result.merged_edges, up=up)
    except (ValueError, RuntimeError) as error:  # a walkable area is a bonus, not a must
        print(f"jaxgng: warning: no walkable area ({error})", file=sys.stderr)
    # the gravity-aligned frame on the floor under the reference camera, when a floor is found:
    # the pictures use it always, the exports with --world floor
    world = None
    if walk is not None and walk.mask.any() and np.isfinite(walk.floor_height):
        world = floor_frame(walk.up, walk.floor_height)
    problem = None
    if args.world == "floor" and world is None:
        problem = (
            "--world floor: no floor was found in the merged map, so no gravity-aligned frame; "
            "the exports (" + ", ".join(args.export) + ") were not written. Check that the "
            "floor is in view (and pass --gravity FILE if it is not the largest plane), or "
            "leave --world out for poses in the reference camera's frame"
        )
    try:
        rig = camera_rig(
            result,
            frames=frames,
            sources=names,
            intrinsics=intrinsics,
            world=world if args.world == "floor" else None,
            reference_frame=args.reference_frame,
        )
    except ValueError as error:  # the calibration itself is still written
        rig, problem = None, f"the exports were not written: {error}"
    data = {
        "cameras": [
            {
                "index": c,
                "view": names[c],
                "frame": frames[c],
                "connected": bool(pose is not None),
                "camera_to_reference": None if pose is None else np.asarray(pose).tolist(),
                # what the pose can be trusted for, and why a view is not placed
                **{
                    key: result.cameras[c][key]
                    for key in CAMERA_REPORT
                    if c < len(result.cameras) and key in result.cameras[c]
                },
            }
            for c, pose in enumerate(result.poses)
        ],
        "reference": names[result.reference],
        "reference_index": int(result.reference),
        "convention": "X_reference = camera_to_reference @ X_camera (metres)",
        "world": None
        if world is None
        else {
            "reference_to_world": world.tolist(),
            "convention": "X_world = reference_to_world @ X_reference (metres); z up, origin on "
            "the floor under the reference camera, x along its view direction on the floor",
            "up_in_reference": np.asarray(walk.up).tolist(),
        },
        "exports": {
            "formats": [] if problem else list(args.export),
            "parent_frame": None if rig is None else rig.parent,
            "frame_convention": "X_parent = T @ X_camera; camera frames x right, y down, "
            "z forward (optical); see jaxgng/io/exports.py",
        },
        "refine": result.refine,
        "groups": result.groups,
        "seconds": result.seconds,
        "walkable_area_m2": None if walk is None else walk.area,
        **(extra or {}),
    }
    data.pop("up", None)
    check_interrupt()
    created = not outdir.exists()
    outdir.mkdir(exist_ok=True)
    try:
        # every output, or none (a failed write, Ctrl-C), and with --force none of an earlier
        # run's that this one does not write: a folder of one run
        with output_unit() as unit:
            for stale in _earlier_outputs(outdir):
                unit.remove(stale)
            write_cloud(outdir / "merged_cloud.ply", result.merged_cloud, overwrite=True)
            save_map(
                outdir / "merged_map.npz",
                (result.merged_nodes, result.merged_edges),
                overwrite=True,
            )
            export_graph_ply(
                outdir / "merged_map.ply", result.merged_nodes, result.merged_edges, overwrite=True
            )
            if args.export and rig is not None and problem is None:
                write_exports(rig, outdir, formats=args.export, overwrite=True)
            if not args.no_png:
                # drawn in the world frame (z up) when the floor was found, else along camera 0's -y
                place = np.eye(4) if world is None else world
                view = {} if world is None else {"up": (0.0, 0.0, 1.0)}
                maps = [
                    move(result.maps[c][0], place @ pose)
                    for c, pose in enumerate(result.poses)
                    if pose is not None
                ]
                nodes = move(result.merged_nodes, place)
                jaxgng.viz.render.render_clouds(
                    outdir / "merged_cloud.png", maps, title="calibrated views", **view
                )
                jaxgng.viz.render.render_map(
                    outdir / "merged_map.png",
                    nodes,
                    result.merged_edges,
                    title="merged topological map",
                    **view,
                )
                mask = walk.mask if walk is not None else np.zeros(len(result.merged_nodes), bool)
                jaxgng.viz.render.render_map(
                    outdir / "walkable.png",
                    nodes,
                    result.merged_edges,
                    highlight=mask,
                    title="walkable area",
                    **view,
                )
                jaxgng.viz.render.render_calibration(
                    outdir / "calibration.png",
                    result,
                    clouds,
                    names=frames,
                    intrinsics=intrinsics,
                    world=world,
                    seed=args.seed,
                )
            # last, so that it lists every file of this run
            data["outputs"] = [p.name for p in unit.paths] + ["extrinsics.json"]
            write_json(outdir / "extrinsics.json", data, overwrite=True)  # checked before the run
    except BaseException:
        if created:  # the folder this run made, left empty
            with contextlib.suppress(OSError):
                outdir.rmdir()
        raise
    return data, walk, problem


def _camera_lines(names, result) -> list[str]:
    """One line per view: placed (with its overlap) or why not."""
    lines = []
    for c, (name, pose) in enumerate(zip(names, result.poses)):
        row = result.cameras[c] if c < len(result.cameras) else {}
        if pose is None:
            reason = row.get("reason") or "not connected to the reference"
            lines.append(f"  {name}: NOT PLACED: {reason}")
        elif c == result.reference:
            lines.append(f"  {name}: reference")
        else:
            overlap = row.get("overlap")
            detail = "" if overlap is None else f" (overlap {overlap:.2f})"
            lines.append(f"  {name}: placed{detail}")
    return lines


def command_calibrate(args) -> int:
    if len(args.views) < 2:
        raise UserError("calibrate needs at least two views")
    if isinstance(args.reference, int) and args.reference >= len(args.views):
        raise UserError(
            f"--reference {args.reference}: there are only {len(args.views)} views "
            f"(0..{len(args.views) - 1}), or pass --reference largest"
        )
    outdir = Path(args.output)
    outputs = _prepare_outdir(outdir, args)
    inputs = [] if args.rgbd else [("the view", v) for v in args.views]
    if args.intrinsics and len(args.intrinsics.split(",")) != 4:
        inputs.append(("the intrinsics file", args.intrinsics))
    inputs.append(("the gravity file", args.gravity))
    check_distinct(
        inputs,
        [("the output", p) for p in outputs],
        fix="write the results into another folder (-o), or move the input out of it",
    )
    # a view's frame is named after its file (a.ply: a) or folder (--rgbd cam0/: cam0)
    frames = _frames([Path(v).name if args.rgbd else Path(v).stem for v in args.views], args)
    intrinsics = None
    if args.rgbd:
        clouds, intrinsics = _read_rgbd_views(args)
    else:
        clouds = [read_points(existing_file(v, "view")) for v in args.views]
    widths = {c.shape[1] for c in clouds}
    if len(widths) > 1:
        raise UserError("views must all have colours or all have none")
    clouds = _check_units(clouds, args.views, args)
    extra = None
    if args.gravity:  # read before the fits: a bad file must not cost them
        try:
            extra = {"up": -read_gravity(existing_file(args.gravity, "gravity file"))}
        except ValueError as error:
            raise UserError(f"--gravity: {error}") from None
    bar = Progress(not args.json)
    try:
        result = jaxgng.calibration.build.build_map(
            clouds,
            seed=args.seed,
            config=gng_config(args),
            refine=args.refine,
            progress=bar,
            reference=args.reference,
            workers=args.workers,
        )
    finally:
        bar.close()
    _, _, problem = _write_calibration(
        outdir,
        result,
        [str(v) for v in args.views],
        args,
        frames=frames,
        clouds=clouds,
        intrinsics=intrinsics,
        extra=extra,
    )
    outputs = [p for p in outputs if p.exists()]
    missing = [args.views[c] for c, ok in enumerate(result.connected) if not ok]
    summary = {
        "command": "calibrate",
        **result.summary(),
        "views": list(args.views),
        "outputs": [str(p) for p in outputs],
    }
    lines = [
        f"{len(clouds)} views, {sum(result.connected)} placed, "
        f"{result.seconds['total']:.1f} s ({args.refine}); poses in the frame of view "
        f"{args.views[result.reference]}"
        + ("" if result.connected[0] else f" (the first view, {args.views[0]}, is not placed)")
    ]
    lines += _camera_lines(args.views, result)
    lines.append(f"wrote {outdir}/ ({', '.join(p.name for p in outputs)})")
    emit(args, summary, lines)
    if problem:
        raise UserError(problem)
    if missing:
        hint = ""
        if isinstance(args.reference, int) and sum(result.connected) == 1 and len(missing) > 1:
            # the chosen reference overlaps nobody: the others may still overlap each other
            hint = (
                f"; view {args.views[args.reference]} (--reference {args.reference}) overlaps "
                "none of them: leave --reference out (largest) to place the views in the "
                "frame of the largest group that can be placed together"
            )
        print(
            f"jaxgng: {len(missing)} view(s) could not be connected: {', '.join(missing)}{hint}",
            file=sys.stderr,
        )
        return EXIT_PARTIAL
    return EXIT_OK


def command_demo(args) -> int:
    outdir = Path(args.output)
    outputs = _prepare_outdir(outdir, args)
    names = [f"camera {c}" for c in range(args.cameras)]
    frames = _frames(names, args)
    start = time.perf_counter()
    if not args.json:
        print(f"rendering {args.cameras} virtual RGB-D cameras in a synthetic room ...")
    scene = jaxgng.scenes.synthetic.demo_scene(n_cameras=args.cameras, seed=args.seed)
    bar = Progress(not args.json)
    try:
        result = jaxgng.calibration.build.build_map(
            scene["clouds"],
            seed=args.seed,
            config=gng_config(args),
            refine=args.refine,
            progress=bar,
            workers=args.workers,
        )
    finally:
        bar.close()
    errors = pose_errors(result.poses, scene["poses"], result.reference)
    greedy_errors = (
        None
        if result.greedy_poses is None
        else pose_errors(result.greedy_poses, scene["poses"], result.reference)
    )
    _, walk, problem = _write_calibration(
        outdir,
        result,
        names,
        args,
        frames=frames,
        clouds=scene["clouds"],
        intrinsics=scene["intrinsics"],
        # gravity as an IMU would give it, expressed in camera 0's frame
        extra={
            "pose_errors": errors,
            "greedy_pose_errors": greedy_errors,
            "up": np.linalg.inv(scene["poses"][result.reference])[:3, :3] @ scene["up"],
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
        "outputs": [str(p) for p in outputs if p.exists()],
    }
    lines = [
        f"{len(names)} cameras, {sum(result.connected)} placed ({args.refine}); "
        f"pose error against the truth (camera -> camera {result.reference}):"
    ]
    for row in errors:
        if row["connected"]:
            lines.append(
                f"  camera {row['camera']}: {row['rotation_deg']:.2f} deg, "
                f"{row['translation_m'] * 100:.1f} cm"
            )
        else:
            reason = result.cameras[row["camera"]].get("reason") or "not connected"
            lines.append(f"  camera {row['camera']}: NOT PLACED: {reason}")
    if walk is not None:
        lines.append(
            f"walkable area {walk.area:.2f} m^2 (free floor {scene['free_floor_area']:.2f}"
            " m^2, part of it out of view)"
        )
    lines.append(f"total {seconds:.1f} s; wrote {outdir}/")
    emit(args, summary, lines)
    if problem:
        raise UserError(problem)
    return EXIT_OK if all(result.connected) else EXIT_PARTIAL
