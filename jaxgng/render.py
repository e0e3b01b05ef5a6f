"""PNG pictures of maps and clouds, headless (matplotlib's Agg canvas; no display, no pyplot).

Each picture has two panels: a 3D perspective view and a plan view looking down ``up``.
Maps and clouds in this project are mostly in an OpenCV camera frame (x right, y down,
z forward), so ``up`` defaults to -y; pass ``up=(0, 0, 1)`` for z-up data (``room_cloud``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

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


def _figure(size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or not all(isinstance(s, (int, np.integer)) and 64 <= s <= 8000 for s in size)
    ):
        raise ValueError(f"size must be (width, height) in pixels, 64 to 8000 each; got {size!r}")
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
