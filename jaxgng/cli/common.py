"""What every command shares: exit codes, user errors, the progress bar, reading inputs."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from jaxgng.io import CLOUD_SUFFIXES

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


def fit_progress(bar: Progress, cfg):
    total = cfg.max_epochs * cfg.n_phases

    def report(event):
        step = (event.get("epoch", 0) - 1) * cfg.n_phases + event.get("phase", 0)
        bar({"stage": "fit", "done": max(0, step), "total": total})

    return report


# --- helpers ----------------------------------------------------------------------------------


def say(args, *lines):
    if not getattr(args, "json", False):
        for line in lines:
            print(line)


def existing_file(path: str, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise UserError(f"{what} {path} does not exist")
    if path.is_dir():
        raise UserError(f"{what} {path} is a folder, not a file")
    if not os.access(path, os.R_OK):
        raise UserError(f"{what} {path} is not readable (check its permissions)")
    return path


def check_outputs(paths, force: bool):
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


def gng_config(args, max_nodes: int | None = None):
    """The ``GNGConfig`` of ``--max-nodes``; else of ``max_nodes``; else the default config."""
    from jaxgng.config import GNGConfig

    chosen = max_nodes if args.max_nodes is None else args.max_nodes
    try:
        return GNGConfig() if chosen is None else GNGConfig(max_nodes=chosen)
    except (ValueError, TypeError) as error:
        raise UserError(f"--max-nodes: {error}") from None


def read_points(path: Path):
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


def read_map_or_cloud(path: Path):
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
    return "cloud", read_points(path), None


def nodes_of(read, args, bar):
    """The map's nodes, fitting the cloud first when ``read`` is one."""
    import jaxgng

    kind, points, _ = read
    if kind == "map":
        return points
    cfg = gng_config(args)
    state = jaxgng.fit(points, seed=args.seed, config=cfg, progress=fit_progress(bar, cfg))
    bar.close()
    return jaxgng.export_graph(state)[0]


def pose_errors(estimated, truth, reference: int = 0):
    """Rotation (deg) and translation (m) error of camera -> reference poses against the truth
    (camera-to-world ``truth`` per camera)."""
    rows = []
    for c, pose in enumerate(estimated):
        if pose is None:
            rows.append({"camera": c, "connected": False})
            continue
        true = np.linalg.inv(truth[reference]) @ truth[c]
        delta = np.linalg.inv(true) @ pose
        u, _, vt = np.linalg.svd(delta[:3, :3])
        rot = u @ vt
        angle = float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1))))
        shift = float(np.linalg.norm(pose[:3, 3] - true[:3, 3]))
        rows.append({"camera": c, "connected": True, "rotation_deg": angle, "translation_m": shift})
    return rows


def emit(args, summary, lines):
    if args.json:
        print(json.dumps(summary, default=jsonable))
    else:
        for line in lines:
            print(line)


def jsonable(value):
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
