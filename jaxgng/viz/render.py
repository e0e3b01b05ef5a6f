"""PNG pictures of maps and clouds, headless (matplotlib's Agg canvas; no display, no pyplot).

Each picture of a map or clouds has two panels: a 3D perspective view and a plan view looking
down ``up``; ``render_calibration`` draws what to trust in a calibration (cameras, verdicts,
residuals, overlaps).
Maps and clouds in this project are mostly in an OpenCV camera frame (x right, y down,
z forward), so ``up`` defaults to -y; pass ``up=(0, 0, 1)`` for z-up data (``room_cloud``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxgng._util.geometry import transform_xyz
from jaxgng.calibration.residuals import calibration_residuals
from jaxgng.io.atomic import _write_atomically
from jaxgng.io.clouds import _check_cloud
from jaxgng.io.maps import _check_graph

CAMERA_UP = (0.0, -1.0, 0.0)
HIGHLIGHT = "#00c853"  # the walkable area's green


def _plot_basis(up) -> np.ndarray:
    """f64[3, 3] rows (e1, e2, up): a right-handed basis whose third axis is ``up``."""
    up = np.asarray(up, np.float64)
    if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) < 1e-9:
        raise ValueError(f"up must be a non-zero 3-vector; got {up}")
    up = up / np.linalg.norm(up)
    seed = np.eye(3)[np.argmin(np.abs(up))]  # the axis least aligned with up
    first = seed - (seed @ up) * up
    first /= np.linalg.norm(first)
    return np.stack([first, np.cross(up, first), up])


def _figure_size(size) -> None:
    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or not all(isinstance(s, (int, np.integer)) and 64 <= s <= 8000 for s in size)
    ):
        raise ValueError(f"size must be (width, height) in pixels, 64 to 8000 each; got {size!r}")


def _figure(size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    _figure_size(size)
    dpi = 100
    figure = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    FigureCanvasAgg(figure)
    view = figure.add_subplot(1, 2, 1, projection="3d")
    plan = figure.add_subplot(1, 2, 2)
    return figure, view, plan, dpi


def _frame_axes(view, plan, xyz: np.ndarray) -> None:
    if len(xyz):
        low, high = xyz.min(0), xyz.max(0)
        middle, half = (low + high) / 2, max(float((high - low).max()) / 2, 1e-3)
        for axis, setter in enumerate((view.set_xlim, view.set_ylim, view.set_zlim)):
            setter(middle[axis] - half, middle[axis] + half)
        view.set_box_aspect((1, 1, 1))
    view.view_init(elev=30, azim=-70)
    view.set_title("3D view", fontsize=9)
    plan.set_aspect("equal", adjustable="datalim")
    plan.set_title("plan (looking down)", fontsize=9)
    plan.set_xlabel("m", fontsize=8)
    plan.set_ylabel("m", fontsize=8)
    for axes in (view, plan):
        axes.tick_params(labelsize=7)


def _save(figure, path: Path, dpi: int, overwrite: bool) -> Path:
    return _write_atomically(
        path, lambda temporary: figure.savefig(temporary, dpi=dpi, format="png"), overwrite
    )


def _check_png(path) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"pictures are written as PNG: the file name must end in .png; got {path}")
    return path


def _heights_to_colours(heights: np.ndarray) -> np.ndarray:
    from matplotlib import colormaps

    span = np.ptp(heights) if len(heights) else 0.0
    scaled = (heights - heights.min()) / span if span > 0 else np.zeros_like(heights)
    return colormaps["viridis"](scaled)[:, :3]


def render_map(
    path,
    nodes,
    edges,
    *,
    title: str | None = None,
    highlight=None,
    up=CAMERA_UP,
    size: tuple[int, int] = (1400, 700),
    overwrite: bool = True,
) -> Path:
    """Draw a topological map: nodes coloured by their rgb (or by height), edges as lines.

    Args:
      path: the ``.png`` to write (atomically).
      nodes: f32[m, 3 | 6] node positions (and colours in [0, 1]).
      edges: i32[k, 2] node index pairs.
      title: a title above both panels.
      highlight: bool[m] nodes to draw in green with the edges between them (the walkable
        area); the other nodes are faded.
      up: the vertical direction of the data, f[3]; -y (OpenCV camera frames) by default.
      size: (width, height) of the picture in pixels.
      overwrite: replace an existing picture (the default, as for any plot).

    Returns:
      The path written.
    """
    from matplotlib.collections import LineCollection
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    path = _check_png(path)
    nodes, edges = _check_graph(nodes, edges)
    if highlight is not None:
        highlight = np.asarray(highlight)
        if highlight.dtype != bool or highlight.shape != (len(nodes),):
            raise ValueError(
                f"highlight must be a bool[m] node mask with m = {len(nodes)}; "
                f"got {highlight.dtype}{list(highlight.shape)}"
            )
    basis = _plot_basis(up)
    xyz = nodes[:, :3].astype(np.float64) @ basis.T
    colours = nodes[:, 3:] if nodes.shape[1] == 6 else _heights_to_colours(xyz[:, 2])
    figure, view, plan, dpi = _figure(size)
    faded = highlight is not None
    marker = float(np.clip(3000 / max(len(nodes), 1), 2, 30))

    if len(edges):
        segments = xyz[edges]  # [k, 2, 3]
        edge_colours = np.full((len(edges), 4), (0.35, 0.35, 0.35, 0.25 if faded else 0.5))
        if highlight is not None:
            both = highlight[edges[:, 0]] & highlight[edges[:, 1]]
            edge_colours[both] = (0.0, 0.78, 0.33, 0.9)
        view.add_collection3d(Line3DCollection(segments, colors=edge_colours, linewidths=0.5))
        plan.add_collection(LineCollection(segments[:, :, :2], colors=edge_colours, linewidths=0.5))
    if len(nodes):
        alpha = 0.35 if faded else 1.0
        view.scatter(*xyz.T, c=colours, s=marker, alpha=alpha, depthshade=False, linewidths=0)
        order = np.argsort(xyz[:, 2])  # plan view: higher nodes drawn over lower ones
        plan.scatter(*xyz[order, :2].T, c=colours[order], s=marker, alpha=alpha, linewidths=0)
    else:
        plan.text(0.5, 0.5, "empty map", ha="center", va="center", transform=plan.transAxes)
    if highlight is not None and highlight.any():
        label = f"walkable ({int(highlight.sum())} nodes)"
        view.scatter(*xyz[highlight].T, c=HIGHLIGHT, s=marker * 1.5, depthshade=False)
        plan.scatter(*xyz[highlight, :2].T, c=HIGHLIGHT, s=marker * 1.5, label=label)
        plan.legend(loc="upper right", fontsize=8)
    _frame_axes(view, plan, xyz)
    if len(xyz):
        plan.autoscale_view()
    figure.suptitle(title or f"map: {len(nodes)} nodes, {len(edges)} edges", fontsize=11)
    return _save(figure, path, dpi, overwrite)


def render_clouds(
    path,
    clouds,
    *,
    title: str | None = None,
    max_points: int = 60_000,
    color_by: str = "rgb",
    labels=None,
    up=CAMERA_UP,
    size: tuple[int, int] = (1400, 700),
    seed: int = 0,
    overwrite: bool = True,
) -> Path:
    """Draw point clouds in one frame (calibrated cameras' clouds, merged).

    Args:
      path: the ``.png`` to write (atomically).
      clouds: a list of f32[D_i, 3 | 6] clouds, already in one common frame.
      title: a title above both panels.
      max_points: points drawn in all, spread over the clouds by size (a seeded random subset).
      color_by: "rgb" draws each point's colour (height where a cloud has none); "cloud" gives
        each cloud its own colour, to show how well the cameras line up.
      labels: a name for each cloud, for the legend (default: "camera i").
      up: the vertical direction of the data, f[3]; -y (OpenCV camera frames) by default.
      size: (width, height) of the picture in pixels.
      seed: integer seed of the subset.
      overwrite: replace an existing picture (the default, as for any plot).

    Returns:
      The path written.
    """
    from matplotlib import colormaps

    path = _check_png(path)
    if isinstance(clouds, np.ndarray) and clouds.ndim == 2:
        clouds = [clouds]
    if not isinstance(clouds, (list, tuple)) or not clouds:
        raise ValueError("clouds must be a non-empty list of [D, 3 | 6] arrays")
    clouds = [_check_cloud(cloud, f"clouds[{i}]") for i, cloud in enumerate(clouds)]
    if color_by not in ("rgb", "cloud"):
        raise ValueError(f"color_by must be 'rgb' or 'cloud'; got {color_by!r}")
    if isinstance(max_points, bool) or not isinstance(max_points, (int, np.integer)):
        raise ValueError(f"max_points must be a positive int; got {max_points!r}")
    if max_points < 1:
        raise ValueError(f"max_points must be a positive int; got {max_points!r}")
    labels = [f"camera {i}" for i in range(len(clouds))] if labels is None else list(labels)
    if len(labels) != len(clouds):
        raise ValueError(f"give one label per cloud: {len(labels)} labels, {len(clouds)} clouds")

    basis = _plot_basis(up)
    rng = np.random.default_rng(seed)
    total = sum(len(cloud) for cloud in clouds)
    palette = colormaps["tab10"]
    figure, view, plan, dpi = _figure(size)
    drawn = []
    for index, cloud in enumerate(clouds):
        keep = min(len(cloud), max(1, int(round(max_points * len(cloud) / max(total, 1)))))
        subset = (
            cloud[np.sort(rng.choice(len(cloud), keep, replace=False))] if len(cloud) else cloud
        )
        xyz = subset[:, :3].astype(np.float64) @ basis.T
        if color_by == "cloud":
            colours = np.broadcast_to(palette(index % 10)[:3], (len(xyz), 3))
        elif subset.shape[1] == 6:
            colours = subset[:, 3:]
        else:
            colours = _heights_to_colours(xyz[:, 2])
        drawn.append((xyz, colours, labels[index]))
    marker = float(np.clip(20_000 / max(sum(len(xyz) for xyz, _, _ in drawn), 1), 0.2, 4))
    for xyz, colours, _ in drawn:
        if len(xyz):
            view.scatter(*xyz.T, c=colours, s=marker, depthshade=False, linewidths=0)
    # the plan view interleaves all clouds by height, so no camera hides another wholesale
    every = np.concatenate([xyz for xyz, _, _ in drawn])
    every_colour = np.concatenate([np.asarray(colours).reshape(-1, 3) for _, colours, _ in drawn])
    order = np.argsort(every[:, 2])
    if len(every):
        plan.scatter(*every[order, :2].T, c=every_colour[order], s=marker, linewidths=0)
    if color_by == "cloud":
        for index, (_, _, label) in enumerate(drawn):
            plan.scatter([], [], c=[palette(index % 10)[:3]], s=20, label=label)
        plan.legend(loc="upper right", fontsize=8, markerscale=1.5)
    _frame_axes(view, plan, every)
    figure.suptitle(title or f"{len(clouds)} clouds, {total} points", fontsize=11)
    return _save(figure, path, dpi, overwrite)


# --- the calibration picture ------------------------------------------------------------------

VERDICT_COLOURS = {
    "reference": "#1565c0",
    "placed": "#2e7d32",
    "ambiguous": "#ef6c00",
    "not placed": "#c62828",
}


def verdict(status: str | None) -> str:
    """The picture's word for a camera's status: reference, placed, ambiguous or not placed."""
    if status in ("reference", "placed", "ambiguous"):
        return status
    return "not placed"


def _frustum(pose, intrinsics, depth: float) -> np.ndarray:
    """f64[5, 3] the apex and the four far corners of a camera's view, in its pose's frame."""
    if intrinsics is not None and intrinsics.width is not None and intrinsics.height is not None:
        left, right = (
            -intrinsics.cx / intrinsics.fx,
            (intrinsics.width - intrinsics.cx) / intrinsics.fx,
        )
        top, bottom = (
            -intrinsics.cy / intrinsics.fy,
            (intrinsics.height - intrinsics.cy) / intrinsics.fy,
        )
    else:  # a 60 x 45 degree view
        right, bottom = np.tan(np.radians(30.0)), np.tan(np.radians(22.5))
        left, top = -right, -bottom
    corners = np.array(
        [[0, 0, 0], [left, top, 1], [right, top, 1], [right, bottom, 1], [left, bottom, 1]]
    )
    corners[1:] *= depth
    return transform_xyz(corners, pose)


def render_calibration(
    path,
    result,
    clouds=None,
    *,
    names=None,
    intrinsics=None,
    world=None,
    up=CAMERA_UP,
    residuals=None,
    scale_m: float = 0.05,
    max_points: int = 40_000,
    title: str | None = None,
    size: tuple[int, int] = (1800, 1050),
    seed: int = 0,
    overwrite: bool = True,
) -> Path:
    """Draw what to trust in a calibration: where each camera is, and how well its points agree.

    Top left, a top view of the placed cameras' points, coloured by camera, each camera drawn as
    a frustum labelled with its verdict (reference / placed; the cameras not placed, ambiguous
    or otherwise, are listed with the reason beside); top right, the pairwise overlap matrix.
    Below, one panel per placed camera: its points coloured by their distance to the other
    cameras' surfaces (``jaxgng.calibration.residuals.calibration_residuals``), on a shared scale
    bar in cm.

    Args:
      path: the ``.png`` to write (atomically).
      result: a ``MultiViewResult``.
      clouds: per camera its cloud in its own frame (what was calibrated), or None to compare
        the map nodes (``calibration_residuals``).
      names: a name per camera (default ``camera i``).
      intrinsics: None, one ``Intrinsics``, or one (or None) per camera: the frustums' shape.
      world: None, or f64[4, 4] reference -> world with z up
      (``jaxgng.analysis.walkable.floor_frame``):
        the top view is then the world's x-y plane, in metres from the floor under the
        reference camera.
      up: without ``world``, the vertical direction in the reference camera's frame.
      residuals: a ``CalibrationResiduals`` already computed (default: computed here).
      scale_m: the distance (m) at the top of the colour scale.
      max_points: points drawn per panel (a seeded random subset).
      title: a title above the panels.
      size: (width, height) in pixels.
      seed: integer seed of the subsets.
      overwrite: replace an existing picture (the default).

    Returns:
      The path written.
    """
    import textwrap

    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    path = _check_png(path)
    poses = list(result.poses)
    n = len(poses)
    names = [f"camera {c}" for c in range(n)] if names is None else [str(x) for x in names]
    if len(names) != n:
        raise ValueError(f"give one name per camera: {len(names)} names, {n} cameras")
    if intrinsics is None or not isinstance(intrinsics, (list, tuple)):
        intrinsics = [intrinsics] * n
    if len(intrinsics) != n:
        raise ValueError(f"give one intrinsics (or None) per camera: {len(intrinsics)}, {n}")
    if not (np.isfinite(scale_m) and scale_m > 0):
        raise ValueError(f"scale_m must be a positive number of metres; got {scale_m}")
    if residuals is None:
        residuals = calibration_residuals(result, clouds, seed=seed)
    if world is not None:
        world = np.asarray(world, np.float64)
        if world.shape != (4, 4) or not np.all(np.isfinite(world)):
            raise ValueError(f"world must be a finite f64[4, 4] transform; got {world.shape}")
        basis, shift = world[:3, :3], world[:3, 3]
    else:
        basis, shift = _plot_basis(up), np.zeros(3)
    rows = list(getattr(result, "cameras", None) or [])
    status = []
    for c, pose in enumerate(poses):
        given = rows[c].get("status") if c < len(rows) else None
        if pose is not None:
            status.append("reference" if c == result.reference else given or "placed")
        else:
            status.append(given or "unconnected")
    placed = [c for c in range(n) if residuals.points[c] is not None and len(residuals.points[c])]
    rng = np.random.default_rng(seed)

    def drawn(c):
        """Camera c's points (plan coordinates + height) and its distances, subsampled."""
        xyz = residuals.points[c].astype(np.float64) @ basis.T + shift
        keep = np.arange(len(xyz))
        if len(keep) > max_points:
            keep = np.sort(rng.choice(len(xyz), max_points, replace=False))
        return xyz[keep], residuals.distance[c][keep]

    views = {c: drawn(c) for c in placed}
    palette = colormaps["tab10"]
    heat = colormaps["inferno"]
    norm = Normalize(0.0, scale_m * 100)

    _figure_size(size)
    dpi = 100
    figure = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    FigureCanvasAgg(figure)
    figure.subplots_adjust(left=0.04, right=0.97, top=0.9, bottom=0.05)
    grid = figure.add_gridspec(2, 1, height_ratios=[1.35, 1.0], hspace=0.25)
    top = grid[0].subgridspec(1, 3, width_ratios=[1.7, 1.0, 0.9], wspace=0.3)
    plan = figure.add_subplot(top[0])
    matrix = figure.add_subplot(top[1])
    notes = figure.add_subplot(top[2])
    columns = max(len(placed), 1)
    bottom = grid[1].subgridspec(1, columns + 1, width_ratios=[1.0] * columns + [0.06], wspace=0.25)

    # top view, coloured by camera, with frustums
    every = np.concatenate([views[c][0] for c in placed]) if placed else np.zeros((0, 3))
    owner = np.concatenate([np.full(len(views[c][0]), c) for c in placed]) if placed else []
    marker = float(np.clip(30_000 / max(len(every), 1), 0.2, 3))
    if len(every):
        order = np.argsort(every[:, 2])
        colours = np.array([palette(int(c) % 10)[:3] for c in range(n)])[np.asarray(owner)]
        plan.scatter(*every[order, :2].T, c=colours[order], s=marker, linewidths=0)
    extent = float(np.ptp(every[:, :2], axis=0).max()) if len(every) else 1.0
    depth = 0.1 * max(extent, 1.0)
    for c in range(n):
        if poses[c] is None:
            continue
        frustum = _frustum(np.asarray(poses[c], np.float64), intrinsics[c], depth)
        flat = (frustum @ basis.T + shift)[:, :2]
        colour = palette(c % 10)[:3]
        for corner in range(1, 5):
            for ends in ([0, corner], [corner, corner % 4 + 1]):
                plan.plot(*flat[ends].T, color="black", linewidth=2.6)
                plan.plot(*flat[ends].T, color=colour, linewidth=1.4)
        plan.scatter(*flat[0], c=[colour], s=60, edgecolors="black", zorder=3)
        word = verdict(status[c])
        plan.annotate(
            f"{names[c]}\n{word}",
            flat[0],
            xytext=(6, 6),
            textcoords="offset points",
            fontsize=8,
            color=VERDICT_COLOURS[word],
            bbox={"boxstyle": "round", "fc": "white", "ec": VERDICT_COLOURS[word], "alpha": 0.85},
        )
    for c in placed:
        plan.scatter([], [], c=[palette(c % 10)[:3]], s=20, label=names[c])
    if placed:
        plan.legend(loc="upper right", fontsize=7, markerscale=1.5)
    plan.set_aspect("equal", adjustable="datalim")
    frame = "world (z up, origin on the floor)" if world is not None else "reference camera"
    plan.set_title(f"top view, by camera ({frame} frame)", fontsize=9)
    plan.set_xlabel("m", fontsize=8)
    plan.set_ylabel("m", fontsize=8)
    plan.tick_params(labelsize=7)

    # pairwise overlap
    shown = np.where(np.isfinite(residuals.overlap), residuals.overlap, np.nan)
    image = matrix.imshow(shown, vmin=0, vmax=1, cmap="viridis")
    for i in range(n):
        for j in range(n):
            if np.isfinite(shown[i, j]):
                matrix.text(
                    j,
                    i,
                    f"{100 * shown[i, j]:.0f}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if shown[i, j] < 0.6 else "black",
                )
    matrix.set_xticks(range(n), names, rotation=45, ha="right", fontsize=7)
    matrix.set_yticks(range(n), names, fontsize=7)
    matrix.set_title(
        f"overlap: % of row's points within {100 * residuals.radius:.0f} cm of column's",
        fontsize=9,
    )
    figure.colorbar(image, ax=matrix, fraction=0.046, pad=0.04).ax.tick_params(labelsize=7)

    # the verdicts, in words
    notes.axis("off")
    lines = []
    for c in range(n):
        word = verdict(status[c])
        residual = residuals.residual_m[c]
        detail = "" if residual is None else f", median residual {100 * residual:.1f} cm"
        reason = "" if c >= len(rows) or poses[c] is not None else rows[c].get("reason") or ""
        lines.append((f"{names[c]}: {word}{detail}", VERDICT_COLOURS[word], reason))
    y = 1.0
    for text, colour, reason in lines:
        notes.text(0, y, text, fontsize=8, color=colour, va="top", transform=notes.transAxes)
        y -= 0.07
        if reason:
            wrapped = textwrap.fill(reason, 48)
            notes.text(
                0.03, y, wrapped, fontsize=7, color="#444444", va="top", transform=notes.transAxes
            )
            y -= 0.055 * (wrapped.count("\n") + 1)
    notes.set_title("verdicts", fontsize=9)

    # per camera: its points by distance to the others' surfaces
    for slot, c in enumerate(placed):
        axes = figure.add_subplot(bottom[slot])
        others = [views[o][0] for o in placed if o != c]
        if others:
            rest = np.concatenate(others)
            axes.scatter(*rest[:, :2].T, c="#d0d0d0", s=marker * 0.5, linewidths=0)
        xyz, distance = views[c]
        alone = ~np.isfinite(distance)
        axes.scatter(*xyz[alone, :2].T, c="#9ecae1", s=marker, linewidths=0)
        seen = np.flatnonzero(~alone)
        seen = seen[np.argsort(distance[seen])]  # the largest drawn last, on top
        axes.scatter(
            *xyz[seen, :2].T, c=heat(norm(100 * distance[seen])), s=marker * 1.5, linewidths=0
        )
        residual = residuals.residual_m[c]
        label = "no overlap" if residual is None else f"median {100 * residual:.1f} cm"
        axes.set_title(
            f"{names[c]}: {label}", fontsize=8, color=VERDICT_COLOURS[verdict(status[c])]
        )
        axes.set_aspect("equal", adjustable="datalim")
        axes.tick_params(labelsize=6)
    if placed:
        bar = figure.colorbar(ScalarMappable(norm, heat), cax=figure.add_subplot(bottom[columns]))
        bar.set_label("distance to the other cameras' surfaces (cm)", fontsize=8)
        bar.ax.tick_params(labelsize=7)
    figure.suptitle(
        title or f"calibration: {len([p for p in poses if p is not None])} of {n} cameras placed",
        fontsize=11,
    )
    return _save(figure, path, dpi, overwrite)
