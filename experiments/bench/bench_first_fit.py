"""A new process's first fit, with the fit's programs prepared one after another or side by side.

    python -m experiments.bench.bench_first_fit --out results/first_fit   (--smoke: a room)

For each way, `jaxgng fit CLOUD -o map.npz --json` runs twice in new processes sharing an empty
compilation cache: the first compiles every program, the second reads them from the cache. "one
after another" is the fit with `StoredProgram.prefetch` turned into a no-op (each program
prepared when it is first called, as before session 10); "side by side" is the default (the
fit's programs prepared at its start on one thread per core, programs new to the cache compiled
at most ``programs.COMPILE_AT_ONCE`` = 2 at a time); "side by side, one compilation at a time"
holds them to one (the default until 2026-12-25). The ways alternate (A B C C B A) so that a
drift of the machine's speed does not favour one. Each run's peak RSS is the child's own. Prints
a table, writes JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from experiments._shared import ROOT
from experiments._shared.results import run_measured

SEQUENTIAL = (
    "import sys, jaxgng._compile.programs as p\n"
    "p.StoredProgram.prefetch = lambda self, *args, **kwargs: None\n"
    "from jaxgng.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)
DEFAULT = "import sys\nfrom jaxgng.cli import main\nsys.exit(main(sys.argv[1:]))\n"
ONE_AT_A_TIME = (
    "import sys, threading, jaxgng._compile.programs as p\n"
    "p._COMPILING = threading.Lock()\n"
    "from jaxgng.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)
WAYS = {
    "one after another": SEQUENTIAL,
    "side by side, one compilation at a time": ONE_AT_A_TIME,
    "side by side (default)": DEFAULT,
}
ORDER = tuple(WAYS)
ORDER = ORDER + ORDER[::-1]  # A B C C B A


def run_twice(code: str, cloud: Path, extra: list[str], out: Path) -> dict:
    """Two CLI fits in new processes sharing an empty cache: wall and fit seconds, peak RSS.

    They run in the repository root, so that ``python -c`` imports the jaxgng of this checkout
    even where it is not installed (as ``python -m experiments...`` does for this script).
    """
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "JAXGNG_CACHE_DIR": cache}
        runs = []
        for _ in range(2):
            target = out / "first_fit_map.npz"
            command = [sys.executable, "-c", code, "fit", str(cloud), "-o", str(target)]
            command += ["--force", "--json", *extra]
            wall, peak, stdout = run_measured(command, env, cwd=ROOT)
            summary = json.loads(stdout)
            with np.load(target) as saved:  # the map itself, to show both ways give the same
                digest = hashlib.sha256(b"".join(saved[k].tobytes() for k in sorted(saved)))
            runs.append(
                {
                    "wall_s": wall,
                    "fit_s": summary["seconds"],
                    "peak_rss_gb": peak,
                    "nodes": summary["nodes"],
                    "map_sha256": digest.hexdigest(),
                }
            )
            target.unlink(missing_ok=True)
    return {"first": runs[0], "second": runs[1]}


def main() -> None:
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--cloud", type=Path, help="default: 7-Scenes frame-000999")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "first_fit")
    parser.add_argument("--smoke", action="store_true", help="a generated room, 150 nodes")
    args = parser.parse_args()
    args.out = args.out.resolve()  # the children run in ROOT
    args.out.mkdir(parents=True, exist_ok=True)
    extra = []
    if args.smoke:
        from jaxgng.io import write_cloud
        from jaxgng.scenes.synthetic import room_cloud

        cloud = args.out / "room.ply"
        write_cloud(cloud, room_cloud(4000, seed=0), overwrite=True)
        extra = ["--max-nodes", "150"]
    elif args.cloud is not None:
        cloud = args.cloud.resolve()
    else:
        data = Path(os.environ.get("JAXGNG_DATA", ROOT.parent / "shared" / "data"))
        cloud = data / "clouds" / "7scenes_redkitchen" / "frame-000999.ply"
    load = os.getloadavg()[0]
    print(f"{cloud.name}, load {load:.2f} at the start", flush=True)
    measured = {way: [] for way in WAYS}
    for way in ORDER:
        result = run_twice(WAYS[way], cloud, extra, args.out)
        measured[way].append(result)
        print(
            f"  {way}: first {result['first']['wall_s']:.1f} s wall "
            f"({result['first']['peak_rss_gb']:.2f} GB), second "
            f"{result['second']['wall_s']:.1f} s wall ({result['second']['peak_rss_gb']:.2f} GB)",
            flush=True,
        )
    lines = [
        "| programs prepared | first process: wall s | its fit s | its peak RSS GB "
        "| second process: wall s | its fit s | its peak RSS GB |",
        "|---|---|---|---|---|---|---|",
    ]
    for way, results in measured.items():

        def cell(run, field, results=results):
            return " / ".join(f"{r[run][field]:.1f}" for r in results)

        def rss(run, results=results):
            return " / ".join(f"{r[run]['peak_rss_gb']:.2f}" for r in results)

        lines.append(
            f"| {way} | {cell('first', 'wall_s')} | {cell('first', 'fit_s')} | {rss('first')} | "
            f"{cell('second', 'wall_s')} | {cell('second', 'fit_s')} | {rss('second')} |"
        )
    medians = {
        way: {
            run: float(np.median([r[run]["wall_s"] for r in results]))
            for run in ("first", "second")
        }
        for way, results in measured.items()
    }
    digests = {
        run[r]["map_sha256"] for results in measured.values() for run in results for r in run
    }
    lines.append(f"\nThe same map in all {2 * len(ORDER)} fits: {len(digests) == 1}.")
    table = "\n".join(lines)
    print(f"\n{table}\n(wall: interpreter start, imports, reading the cloud, fit and saving)")
    (args.out / "first_fit.md").write_text(table + "\n")
    (args.out / "first_fit.json").write_text(
        json.dumps(
            {
                "cloud": str(cloud),
                "load_at_start": load,
                "runs": measured,
                "medians": medians,
                "same_map": len(digests) == 1,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
