"""Many cameras in one compiled call: fit_batch of 1, 2, 4, 8 real frames against fit of each alone.

python -m experiments.bench.bench_scale --out results/bench_scale   (--smoke: tiny frames)
python -m experiments.bench.bench_scale --parts register --out results/bench_scale   (registering)

The clouds are the raw 7-Scenes RedKitchen frames (clouds/7scenes_redkitchen/*.ply, about 300k
points each), padded to one bucket. For each batch size C, in one process and interleaved round
by round so that the shared CPU's load hits every column alike: ``fit_batch`` of the first C
frames unsharded and sharded over ``--devices`` forced CPU devices (a ``camera_mesh``), and ``fit``
of each of the first frames alone. Times are medians over ``--repeats`` rounds, compilation
excluded (it is reported apart, with the number of XLA programs compiled). Memory is XLA's own
figure for the largest compiled phase program (arguments + outputs + temporaries), and the
process's peak RSS at the end. ``x one camera`` is the batch time over the mean time of fitting
one of its cameras alone: the bar is <= 4.5 at C = 4.

Second part, registration at scale (``--parts register``): ``build_map`` on the first C of 8
virtual cameras of the synthetic room (``jaxgng.scenes.synthetic.demo_scene``; maps fitted once,
then reused), for C in ``--reg-cameras`` (2, 4, 8), with ``workers=1`` (one pair at a time), 2
threads and 2 processes, interleaved round by round (map-level ICP of the merges on, as in
``build_map``'s default; it runs between the rounds and is not part of the registration stage).
Per run: pair registrations (first round C(C-1), later rounds only the pairs of new groups), mean
seconds per pair, their sum, the registration stage's wall time (a process pool's start-up
included), the speed-up over ``workers=1`` (wall over wall, medians), and whether the poses are
bit-identical to ``workers=1``.
"""

from __future__ import annotations

import argparse
import os
import sys

# The forced device count must be set before jax is imported.
_DEVICES = 2
for _i, _arg in enumerate(sys.argv):
    if _arg == "--devices" and _i + 1 < len(sys.argv):
        _DEVICES = int(sys.argv[_i + 1])
    elif _arg.startswith("--devices="):
        _DEVICES = int(_arg.split("=", 1)[1])
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={_DEVICES}"
    ).strip()

import json  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxgng  # noqa: E402
from jaxgng._compile.buckets import bucket_length, count_compilations  # noqa: E402
from jaxgng.gng import fitting  # noqa: E402
from jaxgng.gng.cameras import camera_mesh, camera_sharding  # noqa: E402

SMOKE_CONFIG = jaxgng.GNGConfig(
    max_nodes=48, n_starts=4, n_phases=2, learnings_per_phase=1, max_epochs=4, chunk_size=128
)


def load_frames(n: int, smoke: bool) -> tuple[list[np.ndarray], list[str]]:
    """The first ``n`` RedKitchen frames (every 64th point in smoke mode; a generated room when
    the data folder is missing in smoke mode)."""
    from jaxgng._util.data import data_dir, require_data_dir

    found = data_dir()
    if found is None and smoke:
        from jaxgng.scenes.synthetic import room_cloud

        return [room_cloud(1100 + 50 * i, seed=i) for i in range(n)], [f"room{i}" for i in range(n)]
    from jaxgng.io import read_cloud

    paths = sorted((require_data_dir() / "clouds" / "7scenes_redkitchen").glob("frame-*.ply"))[:n]
    if len(paths) < n:
        raise SystemExit(f"need {n} frames in clouds/7scenes_redkitchen; found {len(paths)}")
    clouds = [read_cloud(p) for p in paths]
    if smoke:
        clouds = [c[::200][: 1100 + 50 * i] for i, c in enumerate(clouds)]
    return clouds, [p.stem for p in paths]


def phase_memory(points, valid, seeds, config, mesh) -> int:
    """Bytes XLA plans for the last (largest) phase program: arguments + outputs + temporaries."""
    padded, masks = jaxgng.pad_clouds(
        [p[v] for p, v in zip(points, valid)], length=bucket_length(points.shape[1])
    )
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    if mesh is not None:
        extra = -len(seeds) % mesh.size
        index = np.r_[np.arange(len(seeds)), np.zeros(extra, int)]
        padded, masks, keys = padded[index], masks[index], keys[index]
        put = lambda x: jax.device_put(x, camera_sharding(mesh))
        padded, masks, keys = put(padded), put(masks), put(keys)
    start = fitting._start_batch(padded, masks, keys, cfg=config, mesh=mesh)
    padded, masks, state, regions, per_region = start
    rows, prune = fitting._epoch_inputs(
        regions, per_region, keys, 1, config, fitting._BATCH, mesh=mesh
    )
    done = jnp.zeros(keys.shape, bool)
    if mesh is not None:
        done = jax.device_put(done, camera_sharding(mesh))
    lowered = fitting._phase_batch.lower(
        state,
        padded,
        rows,
        per_region,
        prune,
        1,
        done,
        config.n_phases,
        cfg=config,
        mesh=mesh,
    )
    stats = lowered.compile().memory_analysis()
    if stats is None:
        return -1
    return int(stats.argument_size_in_bytes + stats.output_size_in_bytes + stats.temp_size_in_bytes)


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def timed(fn):
    start = time.perf_counter()
    state = fn()
    jax.block_until_ready(state)
    return time.perf_counter() - start, state


def main():
    parser = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("results/bench_scale"))
    parser.add_argument("--cameras", default="1,2,4,8", help="batch sizes, comma-separated")
    parser.add_argument("--alone", type=int, default=4, help="frames also fitted alone")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--devices", type=int, default=_DEVICES, help="forced CPU devices")
    parser.add_argument("--no-sharded", action="store_true")
    parser.add_argument("--smoke", action="store_true", help="tiny frames and config, seconds")
    parser.add_argument("--parts", default="fit,register", help="fit (fit_batch), register")
    parser.add_argument("--reg-cameras", default="2,4,8", help="cameras of the registration part")
    parser.add_argument("--reg-repeats", type=int, default=3)
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if not parts <= {"fit", "register"}:
        parser.error(f"--parts takes fit and/or register; got {args.parts!r}")
    registration = bench_registration(args) if "register" in parts else None
    if "fit" in parts:
        bench_fit_batch(args, registration)
    else:
        write_result(args, {"smoke": args.smoke, "registration": registration})


def write_result(args, result: dict) -> None:
    result["command"] = " ".join([f"python -m {__spec__.name}", *sys.argv[1:]])
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "bench_scale.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2, default=str))
    tmp.replace(path)
    print(f"wrote {path}")


REG_SETTINGS = (
    ("workers=1", 1, "thread"),
    ("2 threads", 2, "thread"),
    ("2 processes", 2, "process"),
)


def free_core_check(tasks: int = 16, megabytes: int = 16) -> float:
    """Speed-up of 2 threads over 1 on work that releases the GIL (SHA-256 of large buffers):
    how much parallelism the machine offers right now (about 2 with a free second core)."""
    import concurrent.futures
    import hashlib

    buffer = np.random.default_rng(0).bytes(megabytes * 2**20)
    work = lambda _: hashlib.sha256(buffer).digest()
    tick = time.perf_counter()
    list(map(work, range(tasks)))
    alone = time.perf_counter() - tick
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        tick = time.perf_counter()
        list(pool.map(work, range(tasks)))
        both = time.perf_counter() - tick
    return alone / both


def bench_registration(args) -> dict:
    """All-pairs registration of build_map: pair counts, s/pair, wall with 1 and 2 workers."""
    from jaxgng.calibration.build import build_map
    from jaxgng.scenes.synthetic import demo_scene

    sizes = [int(c) for c in args.reg_cameras.split(",")]
    repeats = args.reg_repeats
    settings = REG_SETTINGS
    options = {"refine": "greedy"}  # the registration stage is what this measures
    if args.smoke:
        # two cameras, their voxel clouds as the maps (no fits), threads only: seconds
        sizes, repeats, settings = [2], 1, REG_SETTINGS[:2]
        options.update(representation="voxel", voxel_size=0.05)
    scene = demo_scene(n_cameras=max(sizes), seed=0)
    tick = time.perf_counter()
    maps = build_map(scene["clouds"], seed=0, max_rounds=0, **options).maps
    log(f"registration part: {max(sizes)} maps in {time.perf_counter() - tick:.1f} s")
    runs = {(c, name): [] for c in sizes for name, _, _ in settings}
    free_cores = []
    for round_ in range(repeats):
        free_cores.append(free_core_check(4 if args.smoke else 16))
        for c in sizes:
            for name, workers, pool in settings:
                result = build_map(
                    scene["clouds"][:c],
                    seed=0,
                    maps=maps[:c],
                    workers=workers,
                    pool=pool,
                    **options,
                )
                runs[(c, name)].append(result)
                cost = result.registration
                log(
                    f"round {round_ + 1} C={c} {name}: {cost['pairs']} pairs, "
                    f"wall {cost['wall_seconds']:.2f} s, {cost['seconds_per_pair']:.3f} s/pair"
                )
    rows = []
    for c in sizes:
        base = runs[(c, settings[0][0])]
        base_wall = statistics.median(r.registration["wall_seconds"] for r in base)
        for name, workers, pool in settings:
            results = runs[(c, name)]
            costs = [r.registration for r in results]
            wall = statistics.median(cost["wall_seconds"] for cost in costs)
            identical = all(
                (a is None and b is None)
                or (a is not None and b is not None and np.array_equal(a, b))
                for r in results
                for a, b in zip(r.poses, base[0].poses)
            )
            rows.append(
                {
                    "cameras": c,
                    "setting": name,
                    "workers": workers,
                    "pool": pool,
                    "pairs": costs[0]["pairs"],
                    "pairs_per_round": costs[0]["rounds"],
                    "seconds_per_pair": statistics.median(x["seconds_per_pair"] for x in costs),
                    "pair_seconds": statistics.median(x["pair_seconds"] for x in costs),
                    "wall_seconds": wall,
                    "wall_seconds_all": [x["wall_seconds"] for x in costs],
                    "start_seconds": statistics.median(x["start_seconds"] for x in costs),
                    "speedup": base_wall / wall if wall > 0 else None,
                    "concurrency": statistics.median(x["concurrency"] for x in costs),
                    "identical_to_workers_1": identical,
                    "placed": int(sum(results[0].connected)),
                }
            )
    print(f"## all-pairs registration ({os.cpu_count()} CPU cores, {repeats} rounds, medians)\n")
    print(
        "| cameras | setting | pairs (per round) | s/pair | sum of pair s | wall s | of it start s "
        "| speed-up | pairs in flight | = workers=1 | placed |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['cameras']} | {r['setting']} | {r['pairs']} "
            f"({'+'.join(map(str, r['pairs_per_round']))}) | {r['seconds_per_pair']:.3f} "
            f"| {r['pair_seconds']:.2f} | {r['wall_seconds']:.2f} | {r['start_seconds']:.2f} "
            f"| {r['speedup']:.2f} "
            f"| {r['concurrency']:.2f} | {'yes' if r['identical_to_workers_1'] else 'NO'} "
            f"| {r['placed']}/{r['cameras']} |"
        )
    print(
        f"\nload average at the end: {os.getloadavg()[0]:.1f}; 2 threads on GIL-free work "
        f"(SHA-256, before each round): {', '.join(f'{x:.2f}x' for x in free_cores)}\n"
    )
    return {
        "repeats": repeats,
        "cpu_count": os.cpu_count(),
        "free_core_speedup": free_cores,
        "rows": rows,
    }


def bench_fit_batch(args, registration) -> None:
    sizes = [int(c) for c in args.cameras.split(",")]
    if args.smoke:
        # One bucket for everything, so the smoke run compiles three program sets only.
        sizes, args.repeats, args.alone = [2], 1, 2
    config = SMOKE_CONFIG if args.smoke else jaxgng.GNGConfig()
    clouds, names = load_frames(max(sizes), args.smoke)
    n_alone = min(args.alone, max(sizes))
    points, valid = jaxgng.pad_clouds(clouds)
    seeds = list(range(max(sizes)))
    mesh = None if args.no_sharded or jax.device_count() < 2 else camera_mesh()
    modes = ["plain"] + (["sharded"] if mesh is not None else [])

    def batch_call(c, mode):
        return lambda: jaxgng.fit_batch(
            points[:c],
            valid[:c],
            seeds=seeds[:c],
            config=config,
            mesh=mesh if mode == "sharded" else None,
        )

    def alone_call(c):
        return lambda: jaxgng.fit(clouds[c], seed=seeds[c], config=config)

    # First calls compile; count and time that apart.
    compiled, first_states = {}, {}
    for c in sizes:
        for mode in modes:
            with count_compilations() as counter:
                seconds, state = timed(batch_call(c, mode))
            compiled[(c, mode)] = (counter.count, seconds)
            first_states[(c, mode)] = state
            log(
                f"first call C={c} {mode}: {seconds:.1f} s, {counter.count} new programs "
                f"({counter.loaded} read from the compilation cache)"
            )
    alone_states = []
    for c in range(n_alone):
        with count_compilations() as counter:
            seconds, state = timed(alone_call(c))
        compiled[("alone", c)] = (counter.count, seconds)
        alone_states.append(state)

    times = {key: [] for key in compiled}
    for round_ in range(args.repeats):
        for c in sizes:
            for mode in modes:
                times[(c, mode)].append(timed(batch_call(c, mode))[0])
        for c in range(n_alone):
            times[("alone", c)].append(timed(alone_call(c))[0])
        log(f"round {round_ + 1}: " + ", ".join(f"{k}: {v[-1]:.2f}" for k, v in times.items()))
    median = {key: statistics.median(v) for key, v in times.items()}

    # The maps: a batch camera against the same camera alone; sharded against plain.
    agreement = []
    for c in range(n_alone):
        for size in sizes:
            if c >= size:
                continue
            mine = jaxgng.select(first_states[(size, "plain")], c)
            alone = alone_states[c]
            qe_batch = jaxgng.quantization_error(clouds[c], jaxgng.export_graph(mine)[0])
            qe_alone = jaxgng.quantization_error(clouds[c], jaxgng.export_graph(alone)[0])
            agreement.append(
                {
                    "camera": c,
                    "batch": size,
                    "bit_equal": bool(np.array_equal(mine.weights, alone.weights)),
                    "nodes_batch": int(mine.n_active()),
                    "nodes_alone": int(alone.n_active()),
                    "qe_batch_m": qe_batch,
                    "qe_alone_m": qe_alone,
                }
            )
    sharded_equal = {
        c: bool(
            np.array_equal(first_states[(c, "plain")].weights, first_states[(c, "sharded")].weights)
        )
        for c in sizes
        if "sharded" in modes
    }

    one_camera = statistics.mean(median[("alone", c)] for c in range(n_alone))
    rows = []
    for c in sizes:
        for mode in modes:
            count, first = compiled[(c, mode)]
            rows.append(
                {
                    "cameras": c,
                    "mode": mode if mode == "plain" else f"sharded x{mesh.size}",
                    "points": int(valid[:c].sum()),
                    "padded_rows": bucket_length(points.shape[1]),
                    "seconds": median[(c, mode)],
                    "seconds_per_camera": median[(c, mode)] / c,
                    "times_one_camera": median[(c, mode)] / one_camera,
                    "compilations": count,
                    # first call minus a warm one; with nothing compiled the difference is noise
                    "compile_seconds": max(0.0, first - median[(c, mode)]) if count else 0.0,
                    "phase_program_mib": phase_memory(
                        points[:c], valid[:c], seeds[:c], config, mesh if mode != "plain" else None
                    )
                    / 2**20,
                    "sharded_equal": sharded_equal.get(c) if mode != "plain" else None,
                }
            )
    alone_rows = [
        {
            "frame": names[c],
            "points": len(clouds[c]),
            "seconds": median[("alone", c)],
            "compilations": compiled[("alone", c)][0],
        }
        for c in range(n_alone)
    ]
    peak_rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print(f"## fit_batch scaling ({jax.device_count()} CPU devices, {args.repeats} rounds)\n")
    print(f"one camera alone (mean of {n_alone} fits): {one_camera:.2f} s\n")
    print(
        "| cameras | mode | points | rows/camera | s (median) | s/camera | x one camera "
        "| compiled | compile s | phase MiB | = plain |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        equal = "" if r["sharded_equal"] is None else ("yes" if r["sharded_equal"] else "NO")
        print(
            f"| {r['cameras']} | {r['mode']} | {r['points']} | {r['padded_rows']} "
            f"| {r['seconds']:.2f} | {r['seconds_per_camera']:.2f} | {r['times_one_camera']:.2f} "
            f"| {r['compilations']} | {r['compile_seconds']:.1f} | {r['phase_program_mib']:.0f} "
            f"| {equal} |"
        )
    print("\n| frame alone | points | s (median) | compiled |\n|---|---|---|---|")
    for r in alone_rows:
        print(f"| {r['frame']} | {r['points']} | {r['seconds']:.2f} | {r['compilations']} |")
    print("\n| camera | batch | bit-equal to alone | nodes batch/alone | QE batch/alone (cm) |")
    print("|---|---|---|---|---|")
    for a in agreement:
        print(
            f"| {a['camera']} | {a['batch']} | {a['bit_equal']} | {a['nodes_batch']}/"
            f"{a['nodes_alone']} | {100 * a['qe_batch_m']:.3f}/{100 * a['qe_alone_m']:.3f} |"
        )
    print(f"\npeak RSS {peak_rss_mib:.0f} MiB")

    result = {
        "smoke": args.smoke,
        "registration": registration,
        "devices": jax.device_count(),
        "repeats": args.repeats,
        "config": vars(config) if hasattr(config, "__dict__") else str(config),
        "one_camera_seconds": one_camera,
        "batches": rows,
        "alone": alone_rows,
        "agreement": agreement,
        "all_times": {str(k): v for k, v in times.items()},
        "peak_rss_mib": peak_rss_mib,
    }
    write_result(args, result)


if __name__ == "__main__":
    main()
