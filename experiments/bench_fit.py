"""Fit speed, memory and quantization error of Fast MS-DBL-GNG against voxel downsampling.

python experiments/bench_fit.py --out results/bench_fit        (--smoke: a generated room, seconds)

For the fused 7-Scenes cloud (1,087,409 points) and one raw frame (293,525 points), each in a fresh
subprocess so that its peak RSS is its own: one fit that compiles, then ``--repeats`` timed fits
(median, compilation excluded), the number of XLA compilations in each, the quantization error
of the map, and in the same process Open3D's ``voxel_down_sample`` with the voxel size searched
so that it keeps the same number of points as the map has nodes (its QE and time). Prints a
markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

TARGETS = {"7scenes_redkitchen_fused_world": 10.0, "frame-000999": 3.0}


def _compile_counter():
    import jax

    count = [0]

    def listen(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            count[0] += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    return count


def bench_one(path: str | None, repeats: int, smoke: bool) -> dict:
    counter = _compile_counter()
    import jax

    import jaxgng
    from jaxgng.baselines import voxel_to_count

    if smoke:
        from jaxgng.synthetic import room_cloud

        points, name = room_cloud(12_000, seed=0), "room (smoke)"
        config = jaxgng.GNGConfig(max_nodes=256, n_starts=8, n_phases=4)
    else:
        from jaxgng.io import read_cloud

        points, name = read_cloud(path), Path(path).stem
        config = jaxgng.GNGConfig()

    def timed_fit(seed):
        start = time.perf_counter()
        state = jaxgng.fit(points, seed=seed, config=config)
        jax.block_until_ready(state.weights)
        return time.perf_counter() - start, state

    first_s, state = timed_fit(0)
    first_compiles = counter[0]
    times = []
    for seed in range(1, repeats + 1):
        seconds, state = timed_fit(seed)
        times.append(seconds)
    later_compiles = counter[0] - first_compiles
    fit_s = statistics.median(times)
    nodes, edges = jaxgng.export_graph(state)
    qe = jaxgng.quantization_error(points, nodes)

    voxel = voxel_to_count(points, len(nodes))
    voxel_qe = jaxgng.quantization_error(points, voxel.points)
    return {
        "cloud": name,
        "points": int(len(points)),
        "nodes": int(len(nodes)),
        "edges": int(len(edges)),
        "compile_s": first_s - fit_s,
        "fit_s": fit_s,
        "fit_s_all": times,
        "compilations_first_fit": int(first_compiles),
        "compilations_later_fits": int(later_compiles),
        "qe": qe,
        "voxel_points": int(len(voxel.points)),
        "voxel_size": float(voxel.parameter),
        "voxel_s": voxel.seconds,
        "voxel_qe": voxel_qe,
        "qe_ratio": qe / voxel_qe,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        "target_fit_s": TARGETS.get(name),
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| cloud | points | nodes | compile s | fit s (median) | target s | QE (cm) "
        "| voxel QE (cm) | QE / voxel | peak RSS GB | compilations (first / later fits) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        target = "" if r["target_fit_s"] is None else f"{r['target_fit_s']:.0f}"
        lines.append(
            f"| {r['cloud']} | {r['points']:,} | {r['nodes']} | {r['compile_s']:.1f} | "
            f"{r['fit_s']:.2f} | {target} | {100 * r['qe']:.3f} | {100 * r['voxel_qe']:.3f} | "
            f"{r['qe_ratio']:.3f} | {r['peak_rss_gb']:.2f} | {r['compilations_first_fit']} / "
            f"{r['compilations_later_fits']} |"
        )
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/bench_fit"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: bench one cloud, print JSON
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(bench_one(args.one or None, args.repeats, args.smoke)))
        return
    if args.smoke:
        paths = [""]
    else:
        from jaxgng.data import require_data_dir

        clouds = require_data_dir() / "clouds"
        paths = [
            str(clouds / "7scenes_redkitchen_fused_world.ply"),
            str(clouds / "7scenes_redkitchen/frame-000999.ply"),
        ]
    rows = []
    for path in paths:
        command = [sys.executable, __file__, "--one", path, "--repeats", str(args.repeats)]
        command += ["--smoke"] if args.smoke else []
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            sys.exit(f"benchmark of {path or 'smoke cloud'} failed:\n{done.stderr[-3000:]}")
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    markdown = table(rows)
    print(markdown)
    (args.out / "bench_fit.md").write_text(markdown + "\n")
    (args.out / "bench_fit.json").write_text(json.dumps(rows, indent=1))
    print(f"wrote {args.out / 'bench_fit.md'} and .json")


if __name__ == "__main__":
    main()
