"""What every command shares: exit codes, user errors, the progress bar, reading inputs."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

import jaxgng
from jaxgng.cli import process
from jaxgng.gng.config import GNGConfig
from jaxgng.io import CLOUD_SUFFIXES, load_map, read_cloud
from jaxgng.io.atomic import OutputSet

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
        check_interrupt()  # each step of a long fit or calibration: a Ctrl-C stops it here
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
        check_interrupt()
        step = (event.get("epoch", 0) - 1) * cfg.n_phases + event.get("phase", 0)
        bar({"stage": "fit", "done": max(0, step), "total": total})

    return report


def check_interrupt():
    """Raise ``KeyboardInterrupt`` when a Ctrl-C came, even one Python swallowed
    (``jaxgng/cli/process.py``)."""
    process.check()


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
        # an output that is a symbolic link is written through to the file it names
        target = Path(os.path.realpath(path)) if path.is_symlink() else path
        parent = target.parent if str(target.parent) else Path(".")
        if not parent.is_dir():
            if target is not path:
                raise UserError(
                    f"output {path} is a link to {target}, whose folder does not exist; create "
                    "it, or remove the link"
                )
            raise UserError(f"the folder of output {path} does not exist; create it first")
        check_writable(parent, f"output {path}")


def check_writable(folder: Path, what: str) -> None:
    """Refuse a folder this process cannot create files in (permissions, a read-only disk):
    a hidden file is made there and deleted at once, as the outputs' own temporaries will be."""
    folder = Path(folder)
    problem = None
    if not os.access(folder, os.W_OK | os.X_OK):
        problem = "check its permissions"
    else:
        # a Ctrl-C between making the file and deleting it would leave it behind: held back
        with process.deferred():
            try:
                handle, name = tempfile.mkstemp(prefix=".jaxgng-write-test.", dir=folder)
            except OSError as error:
                problem = error.strerror or str(error)
            else:
                os.close(handle)
                with contextlib.suppress(OSError):
                    os.unlink(name)
        process.check()
    if problem:
        raise UserError(
            f"cannot write into {folder} ({problem}), so {what} could not be written: choose "
            "a folder you can write to"
        )


def check_distinct(inputs, outputs, fix: str = "give the output another name") -> None:
    """Refuse, before any work and with --force or not, an output that is one of the inputs or
    another output (the same path once links are resolved, or the same file under two names).

    Args:
      inputs: ``(what, path)`` pairs of the files the command reads, e.g.
        ``[("the cloud", "in.ply")]``; a None path is skipped.
      outputs: ``(option, path)`` pairs of the files it writes, e.g. ``[("--ply", "o.ply")]``.
      fix: what the user should do when an output is an input.
    """

    def same(a: Path, b: Path) -> bool:
        if os.path.realpath(a) == os.path.realpath(b):
            return True
        try:
            return os.path.samefile(a, b)  # hard links: two names, one file
        except OSError:  # one of them does not exist (yet)
            return False

    named = [(option, Path(path)) for option, path in outputs if path is not None]
    for option, path in named:
        for what, source in inputs:
            if source is not None and same(path, Path(source)):
                raise UserError(
                    f"{option} {path} is {what} {source}: writing it would destroy an input "
                    f"(--force or not); {fix}"
                )
    for i, (option, path) in enumerate(named):
        for other, other_path in named[i + 1 :]:
            if same(path, other_path):
                raise UserError(
                    f"{option} {path} and {other} {other_path} are the same file: give each "
                    "output its own name"
                )


def output_unit():
    """The ``OutputSet`` every command writes its outputs in: all moved into place at the end,
    none when the command fails or is interrupted (a pending Ctrl-C is checked just before the
    moves, and held back while they run)."""
    return OutputSet(before_commit=process.check, guard=process.deferred)


def gng_config(args, max_nodes: int | None = None):
    """The ``GNGConfig`` of ``--max-nodes``; else of ``max_nodes`` (the capacity of fit's
    ``--init`` map); else the default config."""
    chosen = max_nodes if args.max_nodes is None else args.max_nodes
    smallest = 2 * GNGConfig.n_starts  # a fit starts from this many nodes
    if chosen is not None and chosen < smallest:
        if args.max_nodes is None:
            raise UserError(
                f"--init {args.init}: the map has room for {chosen} nodes, fewer than the "
                f"{smallest} a fit starts from, so jaxgng cannot continue it: fit the cloud "
                "afresh (leave --init out), or continue a map saved by jaxgng fit"
            )
        raise UserError(
            f"--max-nodes {chosen}: a map starts from {smallest} nodes, so it needs room for "
            f"at least {smallest}: pass --max-nodes {smallest} or more"
        )
    try:
        return GNGConfig() if chosen is None else GNGConfig(max_nodes=chosen)
    except (ValueError, TypeError) as error:
        raise UserError(f"--max-nodes: {error}") from None


def read_points(path: Path):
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
