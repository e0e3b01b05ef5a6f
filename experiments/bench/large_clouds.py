"""Large clouds: fit time and quantization error against cloud size, every point or a sample.

python -m experiments.bench.large_clouds --out results/large_clouds   (--smoke: a generated room)

Clouds of 0.3M, 1M, 3M and 10M points made from the fused 7-Scenes RedKitchen cloud (1,087,409
points): copies of it, each but the first moved by its own random offset of up to 5 mm per
axis (the same room, denser), from which a random subset of the size is taken. Each size runs
in its own process (its peak RSS its own, an empty compilation cache) and fits, for seeds
0..R-1, with ``GNGConfig.max_points`` set to each sample size below the cloud's size, then with
``max_points=None`` (every point, the paper). The first fit of each configuration may compile
and is not timed (the median of the later fits is reported); the quantization error (eq. 36)
of every map is taken over the whole cloud, and each sample's mean QE is compared with the
full fit's over the same seeds. Prints a markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from experiments._shared import ROOT
from experiments._shared.results import markdown_table, peak_rss_gb

SIZES = (300_000, 1_000_000, 3_000_000, 10_000_000)
SAMPLES = (1_048_576, 1_310_720, 2_097_152)
SMOKE_SIZES = (20_000, 60_000)
SMOKE_SAMPLES = (16_384,)


def make_cloud(base, size: int, seed: int = 0):
    """f32[size, F]: ``size`` rows of copies of ``base``, each copy after the first moved by a
    random offset of up to 5 mm per axis, drawn without replacement."""
    import numpy as np

    rng = np.random.default_rng(seed)
    copies = -(-size // len(base))
    parts = [base]
    for _ in range(1, copies):
        moved = base.copy()
        moved[:, :3] += rng.uniform(-0.005, 0.005, 3).astype(np.float32)
        parts.append(moved)
    pool = np.concatenate(parts) if copies > 1 else base
    if size == len(pool):
        return pool
    return pool[np.sort(rng.choice(len(pool), size=size, replace=False))]


def bench_size(size: int, seeds: int, smoke: bool) -> dict:
    import dataclasses

    import jax
    import numpy as np

    import jaxgng

    if smoke:
        from jaxgng.scenes.synthetic import room_cloud

        base = room_cloud(12_000, seed=0)
        cfg = jaxgng.GNGConfig(max_nodes=256, n_starts=8, n_phases=4)
        samples = SMOKE_SAMPLES
    else:
        from jaxgng._util.data import require_data_dir
        from jaxgng.io import read_cloud

        base = read_cloud(require_data_dir() / "clouds" / "7scenes_redkitchen_fused_world.ply")
        cfg = jaxgng.GNGConfig()
        samples = SAMPLES
    cloud = np.ascontiguousarray(make_cloud(np.asarray(base, np.float32), size))
    del base
    labels = [s for s in samples if s < size] + [None]
    runs = {}
    load_start = os.getloadavg()[0]
    for limit in labels:
        config = dataclasses.replace(cfg, max_points=limit)
        times, qes, cpu = [], [], []
        for seed in range(seeds):
            start, start_cpu = time.perf_counter(), time.process_time()
            state = jaxgng.fit(cloud, seed=seed, config=config)
            jax.block_until_ready(state.weights)
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
            nodes, _ = jaxgng.export_graph(state)
            qes.append(jaxgng.quantization_error(cloud, nodes))
        warm = times[1:] or times
        name = "all points" if limit is None else f"max_points={limit:,}"
        runs[name] = {
            "max_points": limit,
            "fit_s": statistics.median(warm),
            "fit_cpu_s": statistics.median(cpu[1:] or cpu),
            "fit_s_all": times,
            "qe": qes,
            "qe_mean": statistics.fmean(qes),
            "peak_rss_gb": peak_rss_gb(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss),
        }
        print(f"{size:,} {name}: {runs[name]['fit_s']:.2f} s", file=sys.stderr, flush=True)
    full = runs["all points"]["qe_mean"]
    for run in runs.values():
        run["qe_ratio"] = run["qe_mean"] / full
    return {
        "points": size,
        "runs": runs,
        "load_start": load_start,
        "load_end": os.getloadavg()[0],
    }


def table(rows: list[dict]) -> str:
    header = [
        "points", "learns from", "fit s (median)", "CPU s", "QE (cm, mean)", "QE / all points",
        "peak RSS GB (so far)", "load",
    ]  # fmt: skip
    cells = [
        [
            f"{r['points']:,}",
            name,
            f"{run['fit_s']:.2f}",
            f"{run['fit_cpu_s']:.2f}",
            f"{100 * run['qe_mean']:.4f}",
            f"{run['qe_ratio']:.4f}",
            f"{run['peak_rss_gb']:.2f}",
            f"{r['load_start']:.1f}-{r['load_end']:.1f}",
        ]  # fmt: skip
        for r in rows
        for name, run in r["runs"].items()
    ]
    return markdown_table(header, cells)


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results/large_clouds"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="*", help="cloud sizes (default 0.3M-10M)")
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # internal: one size, JSON
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(bench_size(args.one, args.seeds, args.smoke)))
        return
    sizes = args.sizes or (SMOKE_SIZES if args.smoke else SIZES)
    rows = []
    for size in sizes:
        command = [sys.executable, "-m", __spec__.name, "--one", str(size)]
        command += ["--seeds", str(args.seeds)]
        command += ["--smoke"] if args.smoke else []
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "JAXGNG_CACHE_DIR": cache}
            done = subprocess.run(
                command, stdout=subprocess.PIPE, text=True, check=False, env=env, cwd=ROOT
            )
        if done.returncode != 0:
            sys.exit(f"the {size:,}-point cloud failed (its error is above)")
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print("\n".join(table(rows[-1:]).splitlines()[2:]), flush=True)
    markdown = table(rows)
    print(markdown)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "large_clouds.md").write_text(markdown + "\n")
    (args.out / "large_clouds.json").write_text(json.dumps(rows, indent=1))
    print(f"wrote {args.out / 'large_clouds.md'} and .json")


if __name__ == "__main__":
    main()
