"""``jaxgng fit`` and ``jaxgng register``: one map, or the pose between two clouds or maps."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import jaxgng
import jaxgng.viz.render
from jaxgng.analysis.assign import assign_on_host
from jaxgng.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    Progress,
    UserError,
    check_distinct,
    check_interrupt,
    check_outputs,
    emit,
    existing_file,
    fit_progress,
    gng_config,
    nodes_of,
    output_unit,
    read_map_or_cloud,
    read_points,
)
from jaxgng.gng.continuation import check_init
from jaxgng.io import CLOUD_SUFFIXES, export_graph_ply, load_map, save_map, write_cloud
from jaxgng.registration import register
from jaxgng.registration.local_stage import GEOMETRIC


def command_fit(args) -> int:
    source = existing_file(args.cloud, "cloud")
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
    check_distinct(
        [("the cloud", source), ("the map to continue (--init)", args.init)],
        [("-o", output), ("--png", args.png), ("--ply", args.ply), ("--segments", args.segments)],
    )
    check_outputs(outputs, args.force)
    init = _map_to_continue(args.init) if args.init else None
    if init is not None and args.max_nodes not in (None, init.capacity):
        raise UserError(
            f"--init {args.init}: the map has capacity {init.capacity}, a continued map keeps "
            f"it: drop --max-nodes (or pass --max-nodes {init.capacity})"
        )
    cfg = gng_config(args, None if init is None else init.capacity)
    cloud = read_points(source)
    if init is not None:
        try:  # before any work: capacity, feature width, a map with an edge
            check_init(init, cfg, cloud.shape[1])
        except ValueError as error:
            raise UserError(f"--init {args.init}: {error}") from None
    bar = Progress(not args.json)
    start = time.perf_counter()
    state, info = jaxgng.fit(
        cloud,
        seed=args.seed,
        config=cfg,
        progress=fit_progress(bar, cfg),
        return_info=True,
        init=init,
    )
    bar.close()
    seconds = time.perf_counter() - start
    check_interrupt()
    nodes, edges = jaxgng.export_graph(state)
    # on the host: a new process would compile assign's programs for this one call (5 s)
    owner, distance = assign_on_host(cloud, nodes)
    qe = float(np.mean(distance, dtype=np.float64))
    labels = jaxgng.clusters(nodes, edges) if args.segments else None
    meta = {"source": str(source), "seed": args.seed, "max_nodes": cfg.max_nodes}
    if args.init:
        meta["continued_from"] = str(args.init)
    check_interrupt()
    with output_unit():  # every output, or none (a failed write, Ctrl-C)
        save_map(output, state, overwrite=args.force, meta=meta)
        if args.ply:
            export_graph_ply(args.ply, nodes, edges, overwrite=args.force)
        if args.segments:
            # each point takes the segment (connected component) of its nearest node
            colours = jaxgng.segment_colors(labels)
            points = np.hstack([cloud[:, :3], colours[owner]])
            write_cloud(args.segments, points, overwrite=args.force)
        if args.png:
            title = f"{source.name}: {len(nodes)} nodes"
            drawn = nodes
            if labels is not None:  # the nodes drawn in their segment's colour
                drawn = np.hstack([nodes[:, :3], jaxgng.segment_colors(labels)])
                title += f", {labels.max() + 1} segments"
            jaxgng.viz.render.render_map(args.png, drawn, edges, title=title, overwrite=args.force)
    summary = {
        "command": "fit",
        "cloud": str(source),
        "points": int(len(cloud)),
        "nodes": int(len(nodes)),
        "edges": int(len(edges)),
        "epochs": int(info.epochs),
        "quantization_error_m": float(qe),
        "segments": None if labels is None else int(labels.max() + 1),
        "continued_from": args.init,
        "seconds": seconds,
        "outputs": [str(p) for p in outputs],
    }
    emit(
        args,
        summary,
        [
            f"{source}: {len(cloud)} points -> {len(nodes)} nodes, {len(edges)} edges "
            f"in {seconds:.1f} s (quantization error {qe * 100:.2f} cm)",
            *[f"wrote {p}" for p in outputs],
        ],
    )
    return EXIT_OK


def _map_to_continue(name: str):
    """The ``GNGState`` saved in ``name`` (``fit --init``), or a ``UserError`` naming the fix."""
    path = existing_file(name, "map to continue (--init)")
    if path.suffix.lower() != ".npz":
        raise UserError(f"--init {name}: give a map saved by jaxgng fit (.npz)")
    try:
        return load_map(path)
    except ValueError as error:
        raise UserError(f"--init {name}: {error}") from None


def command_register(args) -> int:
    source_path = existing_file(args.source, "source")
    target_path = existing_file(args.target, "target")
    # read (and check) both inputs before fitting either, so a bad second input costs no fit
    inputs = [read_map_or_cloud(source_path), read_map_or_cloud(target_path)]
    gng_config(args)  # --max-nodes is checked before any fit too
    widths = [read[1].shape[1] for read in inputs]
    _check_register_pair(widths, source_path, target_path, args.refinement)
    bar = Progress(not args.json)
    source, target = [nodes_of(read, args, bar) for read in inputs]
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
    emit(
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
