"""The ``jaxgng`` command line: fit, register, calibrate, demo.

Every command checks its arguments and output paths before any work, shows progress on long
steps (on a terminal), prints a summary (``--json``: one JSON object on stdout, nothing else),
and exits non-zero with a one-line message on any user error: 2 for bad arguments, 1 for
unreadable input, an output that exists without ``--force``, or a failed step, 3 when
``calibrate`` / ``demo`` could not connect every camera. Tracebacks are shown only with
``JAXGNG_DEBUG=1``.

Here: the parser and ``main``; the commands in ``maps`` (fit, register) and ``cameras``
(calibrate, demo); what they share (exit codes, progress, reading inputs) in ``common``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from jaxgng.calibration import REFINES, MapOptions
from jaxgng.cli import process
from jaxgng.cli.cameras import command_calibrate, command_demo
from jaxgng.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    MAX_SEED,
    UserError,
)
from jaxgng.cli.maps import command_fit, command_register
from jaxgng.io.exports import FORMATS, check_frame
from jaxgng.registration import METHODS, REFINEMENT, REFINEMENTS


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


def _formats(text):
    if text == "all":
        return FORMATS
    if text == "none":
        return ()
    chosen = [part.strip() for part in text.split(",") if part.strip()]
    unknown = [part for part in chosen if part not in FORMATS]
    if unknown or not chosen:
        raise argparse.ArgumentTypeError(
            f"unknown export format(s) {', '.join(unknown) or repr(text)}: give a comma-separated "
            f"list of {', '.join(FORMATS)}, or all, or none"
        )
    return tuple(f for f in FORMATS if f in chosen)


def _frame(text, prefix=False):
    if prefix and text == "":
        return text
    try:
        return check_frame(text, "a frame name")
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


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

    def exports(p):
        p.add_argument(
            "--export",
            type=_formats,
            default=_formats("all"),
            metavar="FORMATS",
            help="the calibration also as ros2 (tf_static.yaml + tf_static.launch.py), urdf "
            "(cameras.urdf), opencv (extrinsics_opencv.yml), kalibr (camchain.yaml), open3d "
            "(trajectory.json + .log): a comma-separated list, all (default) or none",
        )
        p.add_argument(
            "--world",
            choices=("reference", "floor"),
            default="reference",
            help="the exports' parent frame: reference (default: the reference camera's frame) "
            "or floor (a 'world' frame, z up, origin on the floor under the reference camera)",
        )
        p.add_argument(
            "--frame-prefix",
            type=lambda text: _frame(text, prefix=True),
            default="",
            help="put in front of every camera frame name (frames are named after the views)",
        )
        p.add_argument(
            "--reference-frame",
            type=_frame,
            default=None,
            help="the exports' parent frame name (default: the reference camera's frame, or "
            "world with --world floor)",
        )

    def common(p, outputs=True):
        p.add_argument(
            "--seed", type=_seed, default=0, help=f"integer seed, 0 to {MAX_SEED} (default 0)"
        )
        p.add_argument(
            "--max-nodes",
            type=_positive_int,
            default=None,  # 2000 (GNGConfig's), or the capacity of fit's --init map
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
    fit.add_argument(
        "--init",
        metavar="MAP",
        help="continue this saved map (.npz from jaxgng fit) on the cloud instead of fitting "
        "afresh; its capacity is the default --max-nodes",
    )
    common(fit)
    fit.set_defaults(handler=command_fit)

    reg = sub.add_parser("register", help="register two clouds or saved maps (source -> target)")
    reg.add_argument("source", help="a cloud (.ply, ...) or a saved map (.npz)")
    reg.add_argument("target", help="a cloud (.ply, ...) or a saved map (.npz)")
    reg.add_argument("--method", choices=METHODS, default="ransac")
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
        "--units",
        choices=("auto", "m", "cm", "mm"),
        default="auto",
        help="the views' length unit: auto (default) refuses a view whose size says it is not "
        "metres; cm or mm convert; m takes them as they are",
    )
    cal.add_argument(
        "--refine",
        choices=REFINES,
        default=MapOptions().refine,
        help=f"{MapOptions().refine} (default): every view's pose checked against every other "
        "view's free space, ambiguous views left unplaced, then all refined at once on the "
        "dense clouds; joint: poses that camera cycles confirm, then refined jointly; greedy: "
        "the paper's merging; cycles, posegraph: see docs/multiview.md",
    )
    cal.add_argument(
        "--reference",
        type=_reference,
        default=MapOptions().reference,
        help="the view whose frame the poses are in: 'largest' (default: the first view of the "
        "largest group that can be placed together, the first view itself when it is in it) "
        "or an index (0: the first view, whatever it overlaps)",
    )
    cal.add_argument("--no-png", action="store_true", help="skip the pictures")
    exports(cal)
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
        help=f"as in calibrate (default {MapOptions().refine}): {', '.join(REFINES)}",
    )
    demo.add_argument("--no-png", action="store_true", help="skip the pictures")
    exports(demo)
    workers(demo)
    common(demo)
    demo.set_defaults(handler=command_demo)
    return parser


def main(argv=None) -> int:
    """Run ``jaxgng`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    process.install()  # (the jaxgng program installed it before importing JAX)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse has printed its usage message
        return EXIT_USAGE if exit_.code not in (0, None) else EXIT_OK
    debug = os.environ.get("JAXGNG_DEBUG", "") not in ("", "0")
    try:
        with process.warnings_as_lines():
            process.check()
            code = args.handler(args)
            process.check()  # a Ctrl-C that Python swallowed, or one held back while the
            return code  # outputs were moved into place (they are then written in full)
    except BaseException as error:
        if isinstance(error, KeyboardInterrupt) or process.interrupted():
            # however it surfaced (an error in an import it cut, say): it is the interrupt
            with process.deferred():
                print(f"jaxgng {args.command}: interrupted", file=sys.stderr)
            return process.EXIT_INTERRUPTED
        if not isinstance(error, Exception):  # SystemExit and the like
            raise
        return _report(args.command, error, debug)


def _report(command: str, error: Exception, debug: bool) -> int:
    """Print the one-line message of a failed command; returns its exit status."""
    if isinstance(error, UserError):
        print(f"jaxgng {command}: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    if isinstance(error, FileExistsError):  # an output appeared after the checks, while this ran
        where = error.filename or "an output"
        print(
            f"jaxgng {command}: error: {where} was created by something else while this "
            "command ran; it was left as it is: pass --force to overwrite it",
            file=sys.stderr,
        )
        return EXIT_FAILED
    if debug:
        raise error
    if isinstance(error, (ValueError, TypeError, OSError, ImportError)):
        print(f"jaxgng {command}: error: {error}", file=sys.stderr)
        return EXIT_FAILED
    # never a traceback for a user; JAXGNG_DEBUG=1 shows it
    print(
        f"jaxgng {command}: internal error: {type(error).__name__}: {error} "
        "(run with JAXGNG_DEBUG=1 for the traceback, and please report it)",
        file=sys.stderr,
    )
    return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
