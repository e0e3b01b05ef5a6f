"""Fit speed, memory and quantization error of Fast MS-DBL-GNG, against its own full search.

python -m experiments.bench.bench_fit --out results/bench_fit   (--smoke: a generated room, seconds)

For the fused 7-Scenes cloud (1,087,409 points) and one raw frame (293,525 points), each in a fresh
subprocess with an empty compilation cache (its first fit is a new user's, and its peak RSS its
own), three configurations side by side in that process:
``jaxgng`` (the defaults: candidate winner search), ``full search`` (``candidates=0``, the same
maps computed the slow way: the baseline of the speed-up) and, for the fused cloud,
``max_nodes=8192``. For each: one fit that compiles, then ``--repeats`` timed fits (one for the
8192-node fit, which takes minutes; median, compilation excluded), the XLA compilations, the
quantization error (eq. 36), the share of winner-search chunks that fell back to the full search
in the last phase, and where the time of one fit goes (initialisation, each epoch's shuffle +
phases). Open3D's voxel downsampling to the same point count gives the QE reference. Then
``jaxgng fit`` on the command line for each cloud, twice, in new processes with an empty
persistent compilation cache: the second run finds every program cached, and its peak RSS is
the fit's own (the first run's includes XLA's compiler).

Then ``build_map``'s fitting stage (``multiview._fit_maps``: ``fit_batch`` of the 1 cm voxel
clouds) for the five noisy ICL-NUIM views of ``exact_truth.SETS["table-1"]`` (72k-130k points
each), in a fresh subprocess: one compiling call, then ``--repeats`` timed calls (median wall
and CPU seconds of the process, the load average), beside the same cameras through the batched
programs (``fitting._fit_cameras_at_once``, a ``lax.map`` over the cameras on CPU, what
``fit_batch`` ran on CPU before) and the sum of one ``fit`` per camera, each map checked equal.
Prints a markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from experiments._shared import ROOT
from experiments._shared.results import markdown_table, peak_rss_gb, run_measured

# issue 30's targets (issue 11's were 2.0 and 0.7 s)
TARGETS = {"7scenes_redkitchen_fused_world": 1.0, "frame-000999": 0.3}
BUILD_MAP_FIT_TARGET = 1.0 + 0.5  # issue 30: build_map of 5 cameras, its fitting stage
BUILD_MAP_SET = "table-1"  # exact_truth.SETS: five ICL-NUIM views, noisy depth (seed 0)


def _compile_counter():
    import jax

    count = [0]

    def listen(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            count[0] += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    return count


def _fallback_share(points, state, config) -> float:
    """Share of the last phase's chunks whose winners needed the full search, on ``state``."""
    import jax
    import jax.numpy as jnp

    import jaxgng
    from jaxgng.gng import fitting
    from jaxgng.gng.batches import phase_span
    from jaxgng.gng.learning import SEARCH_CHUNK, learn_rows

    padded, valid = jaxgng.pad_clouds([points], length=jaxgng.bucket_length(len(points)))
    points_j, valid_j = jnp.asarray(padded[0]), jnp.asarray(valid[0])
    key = jax.random.key(0)
    start = fitting._start_jit(points_j, valid_j, key, cfg=config)
    points_j, valid_j, _, regions, per_region = start
    rows, _ = fitting._epoch_inputs(regions, per_region, key, 2, config)
    first, length = phase_span(config.n_phases, per_region, config)
    # the chunks the phase program searches the last phase in, against all M slots
    learn_last = jax.jit(learn_rows, static_argnames=("cfg",))
    acc = learn_last(state, points_j, rows, first, length, cfg=config)
    chunks = -(-int(length) // SEARCH_CHUNK)
    return int(acc.full_searches) / chunks


def large_m(label: str) -> bool:
    return label.startswith("max_nodes")


def bench_config(points, config, repeats, counter) -> dict:
    import jax

    import jaxgng
    from jaxgng.gng.learning import search_candidates

    def timed_fit(seed, events=None):
        start = time.perf_counter()
        progress = None
        if events is not None:
            progress = lambda e: events.append((time.perf_counter() - start, e))
        state = jaxgng.fit(points, seed=seed, config=config, progress=progress)
        jax.block_until_ready(state.weights)
        return time.perf_counter() - start, state

    before = counter[0]
    first_s, state = timed_fit(0)
    first_compiles = counter[0] - before
    times = []
    for seed in range(1, repeats + 1):
        seconds, state = timed_fit(seed)
        times.append(seconds)
    later_compiles = counter[0] - before - first_compiles
    events = []
    timed_fit(repeats + 1, events)  # where the time goes (each event waits for its phase)
    stages, last = {}, 0.0
    for t, e in events:
        name = "initialise" if e["epoch"] == 0 else f"epoch {e['epoch']}"
        stages[name] = stages.get(name, 0.0) + t - last
        last = t
    nodes, edges = jaxgng.export_graph(state)
    return {
        "max_nodes": config.max_nodes,
        "candidates": search_candidates(
            config, jaxgng.bucket_length(len(points)), config.max_nodes
        ),
        "nodes": int(len(nodes)),
        "edges": int(len(edges)),
        "compile_s": first_s - statistics.median(times),
        "fit_s": statistics.median(times),
        "fit_s_all": times,
        "stages_s": stages,
        "compilations_first_fit": int(first_compiles),
        "compilations_later_fits": int(later_compiles),
        "qe": jaxgng.quantization_error(points, nodes),
        "fallback_share": (
            _fallback_share(points, state, config) if config.candidates != 0 else 1.0
        ),
    }


def bench_one(path: str | None, repeats: int, smoke: bool) -> dict:
    import dataclasses

    counter = _compile_counter()
    import jaxgng
    from jaxgng.baselines import voxel_to_count

    if smoke:
        from jaxgng.scenes.synthetic import room_cloud

        points, name = room_cloud(12_000, seed=0), "room (smoke)"
        base = jaxgng.GNGConfig(max_nodes=256, n_starts=8, n_phases=4)
    else:
        from jaxgng.io import read_cloud

        points, name = read_cloud(path), Path(path).stem
        base = jaxgng.GNGConfig()
    configs = {"jaxgng": base, "full search": dataclasses.replace(base, candidates=0)}
    if name == "7scenes_redkitchen_fused_world" or smoke:
        large = 2 * base.max_nodes if smoke else 8192
        configs[f"max_nodes={large}"] = dataclasses.replace(base, max_nodes=large)
    runs, peak_rss = {}, None
    for label, config in configs.items():
        if label.startswith("max_nodes"):  # the peak RSS of the default capacity, before it
            peak_rss = peak_rss_gb(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
        # the 8192-node fit takes minutes: timed once
        runs[label] = bench_config(points, config, 1 if large_m(label) else repeats, counter)
        print(f"{name} {label}: {runs[label]['fit_s']:.2f} s", file=sys.stderr, flush=True)
    peak_all = peak_rss_gb(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    voxel = voxel_to_count(points, runs["jaxgng"]["nodes"])
    return {
        "cloud": name,
        "points": int(len(points)),
        "runs": runs,
        "speedup": runs["full search"]["fit_s"] / runs["jaxgng"]["fit_s"],
        "same_qe_as_full": runs["jaxgng"]["qe"] == runs["full search"]["qe"],
        "voxel_qe": jaxgng.quantization_error(points, voxel.points),
        "voxel_s": voxel.seconds,
        "peak_rss_gb": peak_all if peak_rss is None else peak_rss,
        "peak_rss_gb_with_large_m": peak_all,
        "target_fit_s": TARGETS.get(name),
    }


def bench_build_map_fit(repeats: int, smoke: bool) -> dict:
    """``build_map``'s fitting stage of five views, against the batched programs and fits."""
    import jax
    import numpy as np

    import jaxgng
    from jaxgng._util.geometry import voxel
    from jaxgng.calibration import build as multiview
    from jaxgng.gng import fitting

    if smoke:
        from jaxgng.scenes.synthetic import room_cloud

        clouds = [room_cloud(12_000 + 1500 * c, seed=c) for c in range(3)]
        config, voxel_size, name = (
            jaxgng.GNGConfig(max_nodes=256, n_starts=8, n_phases=4),
            0.01,
            "rooms (smoke)",
        )
    else:
        from experiments.studies import exact_truth

        root = exact_truth.data_root()
        frames = exact_truth.SETS[BUILD_MAP_SET]
        clouds = [exact_truth.read_view(root, frame, True, 0) for frame in frames]
        config, voxel_size = jaxgng.GNGConfig(), jaxgng.MapOptions().voxel_size
        name = f"ICL-NUIM {BUILD_MAP_SET} {frames}, noisy"
    dense = [voxel(cloud, voxel_size) for cloud in clouds]
    # the batched programs on the same padded clouds and keys as _fit_maps gives fit_batch
    prepared = [fitting.prepare_points(c, config) for c in dense]
    padded, valid = jaxgng.pad_clouds(
        prepared, length=jaxgng.bucket_length(max(map(len, prepared)))
    )
    keys = jax.random.split(jax.random.key(0), len(dense))
    none = [None] * len(dense)

    def stage():
        return multiview._fit_maps(dense, clouds, config, 0)

    def batched():
        state, _ = fitting._fit_cameras_at_once(
            padded, valid, keys, config, None, False, none, prepared, None
        )
        return [jaxgng.export_graph(jaxgng.select(state, c)) for c in range(len(dense))]

    def alone():
        return [
            jaxgng.export_graph(jaxgng.fit(p, key=k, config=config)) for p, k in zip(prepared, keys)
        ]

    ways = {
        "build_map fitting stage": stage,
        "batched programs (lax.map)": batched,
        "one fit per camera": alone,
    }
    maps = {label: way() for label, way in ways.items()}  # compiles (or reads) the programs
    same = all(
        np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        for other in maps.values()
        for a, b in zip(other, maps["build_map fitting stage"])
    )
    timings = {label: [] for label in ways}
    for _ in range(repeats):
        for label, way in ways.items():  # interleaved: the load drifts alike for all three
            load = os.getloadavg()[0]
            wall, cpu = time.perf_counter(), time.process_time()
            way()
            timings[label].append((time.perf_counter() - wall, time.process_time() - cpu, load))
    runs = {
        label: {
            "wall_s": statistics.median(t[0] for t in rows),
            "cpu_s": statistics.median(t[1] for t in rows),
            "all": rows,
        }
        for label, rows in timings.items()
    }
    return {
        "clouds": name,
        "points": [int(len(c)) for c in dense],
        "runs": runs,
        "same_maps": bool(same),
        "threads": fitting._cores(),
        "target_s": BUILD_MAP_FIT_TARGET,
    }


def build_map_table(result: dict) -> str:
    lines = [
        f"build_map's fitting stage, {result['clouds']}: {len(result['points'])} voxel clouds of "
        f"{', '.join(f'{n:,}' for n in result['points'])} points; maps equal: "
        f"{result['same_maps']}; {result['threads']} camera threads; target "
        f"{result['target_s']} s (warm)",
        "",
        "| how | wall s (median) | CPU s (median) | wall s (each @ load) |",
        "|---|---|---|---|",
    ]
    for label, run in result["runs"].items():
        each = ", ".join(f"{w:.2f} @ {load:.1f}" for w, _, load in run["all"])
        lines.append(f"| {label} | {run['wall_s']:.2f} | {run['cpu_s']:.2f} | {each} |")
    return "\n".join(lines)


def bench_cli(path: str, out: Path) -> dict:
    """``jaxgng fit PATH -o map.npz`` twice in new processes sharing an empty cache.

    Returns each run's wall time and peak RSS (the child's own, from ``os.wait4``): the first
    run's includes XLA's compiler, the second's (every program read from the cache) is the fit's.
    """
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "JAXGNG_CACHE_DIR": cache}
        walls, peaks = [], []
        for run in range(2):
            target = out / f"cli_map_{run}.npz"
            target.unlink(missing_ok=True)
            command = [jaxgng_program(), "fit", path, "-o", str(target), "--force"]
            wall, peak, _ = run_measured(command, env)
            walls.append(wall)
            peaks.append(peak)
            target.unlink(missing_ok=True)
    return {
        "cloud": Path(path).stem,
        "first_wall_s": walls[0],
        "second_wall_s": walls[1],
        "first_peak_rss_gb": peaks[0],
        "second_peak_rss_gb": peaks[1],
    }


def jaxgng_program() -> str:
    """The ``jaxgng`` program of this Python's environment (found beside ``sys.executable``, so
    a run without the virtual environment activated measures the same install), else on PATH."""
    found = shutil.which("jaxgng", path=str(Path(sys.executable).parent)) or shutil.which("jaxgng")
    if found is None:
        sys.exit("the jaxgng program is not installed here: pip install -e . first")
    return found


def table(rows: list[dict]) -> str:
    header = [
        "cloud", "points", "search", "nodes", "compile s", "fit s (median)", "target s",
        "x full search", "QE (cm)", "voxel QE (cm)", "fallback share",
        "where the time goes (s)", "peak RSS GB", "compilations (first / later)",
    ]  # fmt: skip
    cells = []
    for r in rows:
        full = r["runs"]["full search"]["fit_s"]
        for label, run in r["runs"].items():
            target = "" if r["target_fit_s"] is None or label != "jaxgng" else r["target_fit_s"]
            stages = ", ".join(f"{k} {v:.2f}" for k, v in run["stages_s"].items())
            large = label.startswith("max_nodes")
            rss = r["peak_rss_gb_with_large_m"] if large else r["peak_rss_gb"]
            cells.append(
                [
                    r["cloud"],
                    f"{r['points']:,}",
                    label,
                    run["nodes"],
                    f"{run['compile_s']:.1f}",
                    f"{run['fit_s']:.2f}",
                    target,
                    f"{full / run['fit_s']:.2f}",
                    f"{100 * run['qe']:.3f}",
                    f"{100 * r['voxel_qe']:.3f}",
                    f"{run['fallback_share']:.3f}",
                    stages,
                    f"{rss:.2f}",
                    f"{run['compilations_first_fit']} / {run['compilations_later_fits']}",
                ]  # fmt: skip
            )
    return markdown_table(header, cells)


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results/bench_fit"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: bench one cloud, print JSON
    parser.add_argument("--build-map-only", action="store_true", help="only build_map's fits")
    parser.add_argument("--build-map", action="store_true", help=argparse.SUPPRESS)  # internal
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(bench_one(args.one or None, args.repeats, args.smoke)))
        return
    if args.build_map:
        print(json.dumps(bench_build_map_fit(args.repeats, args.smoke)))
        return
    command = [sys.executable, "-m", __spec__.name, "--build-map", "--repeats", str(args.repeats)]
    command += ["--smoke"] if args.smoke else []
    # the cache as it is: the stage is timed warm (its programs are compiled or read first)
    done = subprocess.run(command, stdout=subprocess.PIPE, text=True, check=False, cwd=ROOT)
    if done.returncode != 0:
        sys.exit("benchmark of build_map's fitting stage failed (its error is above)")
    build_map = json.loads(done.stdout.strip().splitlines()[-1])
    print(build_map_table(build_map), flush=True)
    if args.build_map_only:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_build_map_fit.md").write_text(build_map_table(build_map) + "\n")
        (args.out / "bench_build_map_fit.json").write_text(json.dumps(build_map, indent=1))
        print(f"wrote {args.out / 'bench_build_map_fit.md'} and .json")
        return
    if args.smoke:
        paths = [""]
    else:
        from jaxgng._util.data import require_data_dir

        clouds = require_data_dir() / "clouds"
        paths = [
            str(clouds / "7scenes_redkitchen_fused_world.ply"),
            str(clouds / "7scenes_redkitchen/frame-000999.ply"),
        ]
    rows = []
    for path in paths:
        command = [sys.executable, "-m", __spec__.name, "--one", path]
        command += ["--repeats", str(args.repeats)]
        command += ["--smoke"] if args.smoke else []
        # stderr passes through: each configuration reports its time as it finishes. An empty
        # compilation cache, so that "compile s" and the peak RSS are a new user's first fit.
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "JAXGNG_CACHE_DIR": cache}
            done = subprocess.run(
                command, stdout=subprocess.PIPE, text=True, check=False, env=env, cwd=ROOT
            )
        if done.returncode != 0:
            sys.exit(f"benchmark of {path or 'smoke cloud'} failed (its error is above)")
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print("\n".join(table(rows[-1:]).splitlines()[2:]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    markdown = table(rows)
    cli = []
    if not args.smoke:
        for path in paths:
            cli.append(bench_cli(path, args.out))
            run = cli[-1]
            markdown += (
                f"\n\n`jaxgng fit {run['cloud']}.ply -o map.npz` in a new process: "
                f"{run['first_wall_s']:.1f} s (peak RSS {run['first_peak_rss_gb']:.2f} GB) "
                "with an empty compilation cache, "
                f"{run['second_wall_s']:.1f} s (peak RSS {run['second_peak_rss_gb']:.2f} GB) "
                "the second time (wall, interpreter start included)."
            )
    markdown += "\n\n" + build_map_table(build_map)
    print(markdown)
    (args.out / "bench_fit.md").write_text(markdown + "\n")
    record = dict(fits=rows, cli=cli, build_map_fit=build_map)
    (args.out / "bench_fit.json").write_text(json.dumps(record, indent=1))
    print(f"wrote {args.out / 'bench_fit.md'} and .json")


if __name__ == "__main__":
    main()
