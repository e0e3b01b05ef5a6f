"""Table 4: GNG methods on real clouds (voxel 0.01 first): quantization error and fit time.

python -m experiments.paper.table4_gng_methods --runs 5 --out results/table4 [--resume]
python -m experiments.paper.table4_gng_methods --smoke   (seconds, a generated room)

Times are wall-clock seconds of one fit after an untimed warm-up that compiles every program
the fit uses for that cloud, on this machine's CPU. Every GNG stops when the node count at the
end of an epoch reaches max_nodes, or at its time cap (then the table says how many nodes it
reached). MS-BL-GNG, FCM-BL-GNG and Fast MS-BL-GNG take minutes to tens of minutes per
2000-node fit here, so by default they run capped and ``--slow-runs`` times per cloud (both in
the table heading). "Voxel 2000" is Open3D voxel downsampling of the same (already voxelised)
cloud with the size searched to 2000 +- 2 % points, the bar's "voxel at 2000 points".
The JSON is rewritten after every (cloud, method); ``--resume`` keeps what it holds.
"""

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxgng
from experiments._shared import EXPERIMENTS, ROOT
from experiments._shared.results import (
    downsample_records,
    load_average,
    load_records,
    markdown_table,
    plot_qe_time,
    provenance,
    replace_section,
    save_records,
    summarise,
    write_text_atomic,
)
from jaxgng.baselines import (
    BatchGNGConfig,
    FCMBLGNGConfig,
    StandardGNGConfig,
    dbl_gng,
    fast_ms_bl_gng,
    fcm_bl_gng,
    ms_bl,
    ms_bl_gng,
    standard_gng,
    voxel_downsample,
    voxel_to_count,
)

OURS = "Fast MS-DBL-GNG 2"
VOXEL = "Voxel 2000"
SLOW = ("MS-BL-GNG", "FCM-BL-GNG", "Fast MS-BL-GNG")
# Seconds per fit. Standard GNG and DBL-GNG finish far below theirs (a guard against a hang);
# the slow three are stopped by theirs (their fewest-nodes column says where).
DEFAULT_CAPS = {
    "Standard GNG": 600.0,
    "DBL-GNG": 300.0,
    "MS-BL-GNG": 30.0,
    "FCM-BL-GNG": 15.0,
    "Fast MS-BL-GNG": 30.0,
}


def warm_batch_methods(cloud, cfg: BatchGNGConfig):
    """Compile every program of MS-BL-GNG and Fast MS-BL-GNG for this cloud (one batch each).

    Their schedules compile one program per scale as they reach it, so a short capped run
    would leave the later scales' compilation inside the timed fit.
    """
    points = jnp.asarray(cloud)
    carry = ms_bl.initial_carry(points, jnp.arange(3, dtype=jnp.int32), cfg.max_nodes)
    for scale in range(1, cfg.n_scales + 1):
        n_batches = 2 ** (cfg.n_scales - scale)
        batch_size = len(cloud) // n_batches
        batches = ms_bl._cut_pass(points, jax.random.key(0), batch_size, n_batches)
        jax.block_until_ready(ms_bl.learn_batch_jit(carry, batches[0], cfg))
        batch = points if scale == cfg.n_scales else points[:batch_size]
        jax.block_until_ready(ms_bl.learn_batch_jit(carry, batch, cfg, add_if_silent=True))
    # The glue around them (initial nodes, shuffles, counts): one iteration of each method.
    ms_bl_gng(cloud, seed=10_000, config=cfg, time_limit_s=0)
    fast_ms_bl_gng(cloud, seed=10_000, config=cfg, time_limit_s=0)


def methods(max_nodes, caps, smoke):
    """name -> (fit(cloud, seed) -> GNGState, warm_up(cloud)) for every GNG row."""
    base = dict(max_nodes=max_nodes)
    if smoke:
        base.update(n_starts=10, n_phases=4)
    std_cfg = StandardGNGConfig(max_nodes=max_nodes)
    dbl_cfg = jaxgng.GNGConfig(**base)
    batch_cfg = BatchGNGConfig(max_nodes=max_nodes, n_scales=4 if smoke else 6)
    fcm_cfg = FCMBLGNGConfig(max_nodes=max_nodes)

    def baseline(fn, cfg, name):
        def run(cloud, seed):
            return fn(cloud, seed=seed, config=cfg, time_limit_s=caps[name])

        # time_limit_s=0: one epoch, which compiles the method's only program.
        return run, lambda cloud: fn(cloud, seed=10_000, config=cfg, time_limit_s=0)

    table = {
        "Standard GNG": baseline(standard_gng, std_cfg, "Standard GNG"),
        "DBL-GNG": baseline(dbl_gng, dbl_cfg, "DBL-GNG"),
        "MS-BL-GNG": (
            baseline(ms_bl_gng, batch_cfg, "MS-BL-GNG")[0],
            lambda cloud: warm_batch_methods(cloud, batch_cfg),
        ),
        "FCM-BL-GNG": baseline(fcm_bl_gng, fcm_cfg, "FCM-BL-GNG"),
        # Compiled by MS-BL-GNG's warm-up (the same programs).
        "Fast MS-BL-GNG": (
            baseline(fast_ms_bl_gng, batch_cfg, "Fast MS-BL-GNG")[0],
            lambda cloud: warm_batch_methods(cloud, batch_cfg),
        ),
    }
    for k in (1, 2, 3):
        cfg = jaxgng.GNGConfig(learnings_per_phase=k, **base)

        def run(cloud, seed, cfg=cfg):
            return jaxgng.fit(cloud, seed=seed, config=cfg)

        table[f"Fast MS-DBL-GNG {k}"] = (run, lambda cloud, run=run: run(cloud, 10_000))
    return table


def cloud_paths(args) -> dict:
    if args.smoke:
        return {"room": None}
    from jaxgng._util.data import require_data_dir

    root = require_data_dir() / "clouds"
    paths = sorted((root / "7scenes_redkitchen").glob("frame-*.ply"))
    if not args.frames_only:
        paths += sorted((root / "sun3d_studyroom").glob("fragment-*.ply"))
    return {p.stem: p for p in paths}


def read(path):
    if path is None:
        from jaxgng.scenes.synthetic import room_cloud

        return room_cloud(4000, seed=0)
    from jaxgng.io import read_cloud

    return voxel_downsample(read_cloud(path), 0.01)


def run_method(name, cloud_name, cloud, fit, warm_up, seeds):
    warm_up(cloud)  # compile for this cloud size, untimed
    records = []
    for seed in seeds:
        start = time.perf_counter()
        state = fit(cloud, seed)
        nodes, edges = jaxgng.export_graph(state)
        seconds = time.perf_counter() - start
        qe = jaxgng.quantization_error(cloud, nodes)
        records.append(
            dict(
                cloud=cloud_name,
                points=len(cloud),
                method=name,
                seed=seed,
                qe=qe,
                seconds=seconds,
                nodes=len(nodes),
                edges=len(edges),
            )
        )
        print(
            f"{cloud_name} {name} seed {seed}: qe {qe:.5f} {seconds:.2f} s {len(nodes)} nodes",
            flush=True,
        )
    return records


def run_voxel(cloud_name, cloud, target, seeds):
    records = downsample_records(
        cloud_name, cloud, VOXEL, voxel_to_count, voxel_downsample, target, seeds
    )
    print(f"{cloud_name} {VOXEL}: qe {records[0]['qe']:.5f} {records[0]['nodes']} points")
    return records


def parse_caps(items, parser):
    caps = dict(DEFAULT_CAPS)
    for item in items:
        name, _, seconds = item.rpartition("=")
        if name not in caps:
            parser.error(f"--cap {item!r}: the method must be one of {sorted(caps)}")
        try:
            caps[name] = float(seconds)
        except ValueError:
            parser.error(f"--cap {item!r}: give METHOD=SECONDS, e.g. 'MS-BL-GNG=60'")
        if not caps[name] > 0:
            parser.error(f"--cap {item!r}: the cap must be > 0 seconds")
    return caps


def main():
    parser = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__)
    parser.add_argument("--runs", type=int, default=5, help="seeded runs per cloud")
    parser.add_argument(
        "--slow-runs", type=int, default=1, help="runs of " + ", ".join(SLOW) + " per cloud"
    )
    parser.add_argument(
        "--cap",
        action="append",
        default=[],
        metavar="METHOD=SECONDS",
        help=f"time cap per fit (repeatable); defaults {DEFAULT_CAPS}",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "table4")
    parser.add_argument("--max-nodes", type=int, default=2000)
    parser.add_argument("--frames-only", action="store_true", help="the 7-Scenes frames only")
    parser.add_argument("--resume", action="store_true", help="keep the (cloud, method)s done")
    parser.add_argument(
        "--report-only", action="store_true", help="no fits: the tables from the JSON (--resume)"
    )
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--results-md", type=Path, default=EXPERIMENTS / "RESULTS.md")
    args = parser.parse_args()
    started, load_at_start = time.perf_counter(), load_average()
    if args.runs < 1 or args.slow_runs < 1:
        parser.error("--runs and --slow-runs must be >= 1")
    caps = parse_caps(args.cap, parser)
    if args.smoke:
        args.runs, args.slow_runs, args.max_nodes = 1, 1, 100
    args.out.mkdir(parents=True, exist_ok=True)
    json_path = args.out / "table4.json"
    settings = dict(
        runs=args.runs,
        slow_runs=args.slow_runs,
        caps=caps,
        max_nodes=args.max_nodes,
        smoke=args.smoke,
    )
    try:
        records = load_records(json_path, args.resume or args.report_only, settings)
    except ValueError as err:
        parser.error(str(err))

    paths = cloud_paths(args)
    table = methods(args.max_nodes, caps, args.smoke)
    names = [*table, VOXEL]
    for cloud_name, path in paths.items():
        if args.report_only:
            break
        cloud = None  # read only if some method of this cloud is still to run
        for name in names:
            if any(r["cloud"] == cloud_name and r["method"] == name for r in records):
                continue
            cloud = read(path) if cloud is None else cloud
            seeds = range(args.slow_runs if name in SLOW else args.runs)
            if name == VOXEL:
                records += run_voxel(cloud_name, cloud, args.max_nodes, seeds)
            else:
                records += run_method(name, cloud_name, cloud, *table[name], seeds)
            save_records(json_path, settings, records)

    # Only clouds that every method has run: a table of unequal clouds would compare nothing.
    done = [
        c
        for c in paths
        if all(any(r["cloud"] == c and r["method"] == m for r in records) for m in names)
    ]
    if not done:
        parser.error(f"no cloud has every method in {json_path} yet")
    shown = [r for r in records if r["cloud"] in done]
    summary = summarise(shown, names)
    md = markdown(summary, args, caps, len(done))
    missing = [c for c in paths if c not in done]
    if missing:
        md += f"\n(Not run to the end, left out: {', '.join(missing)}.)\n"
    text = md + "\n" + claims(summary, shown, args.max_nodes)
    print(text)
    save_records(json_path, settings, records, summary=summary)  # every record, shown or not
    write_text_atomic(args.out / "table4.md", text)
    plot_qe_time(summary, args.out / "table4_qe_time.png", xlabel="fit time (s)")
    if not args.smoke:
        command = "python -m experiments.paper.table4_gng_methods " + " ".join(sys.argv[1:])
        ran = provenance(command.strip(), load_at_start, time.perf_counter() - started)
        replace_section(args.results_md, "table4", f"{ran}\n\n{text}")


def markdown(summary, args, caps, n_clouds):
    slow = ", ".join(f"{m} {caps[m]:g} s" for m in SLOW)
    heading = (
        f"## Table 4: GNG methods ({n_clouds} clouds voxelised at 0.01; {args.runs} seeded runs "
        f"per cloud, {args.slow_runs} for {', '.join(SLOW)}; mean +- std over all runs; time "
        f"caps per fit: {slow}, Standard GNG {caps['Standard GNG']:g} s, DBL-GNG "
        f"{caps['DBL-GNG']:g} s)"
    )
    rows = [
        [
            method,
            s["n"],
            f"{s['qe_mean']:.5f} +- {s['qe_std']:.5f}",
            f"{s['s_mean']:.2f} +- {s['s_std']:.2f}",
            s["nodes_min"],
        ]
        for method, s in summary.items()
    ]
    header = ["method", "fits", "quantization error (m)", "time (s)", "fewest nodes"]
    return heading + "\n\n" + markdown_table(header, rows) + "\n"


def paired(records, a, b, key, clouds=None):
    """``b``'s ``key`` over ``a``'s for every (cloud, seed) both ran (on ``clouds`` if given)."""

    def by_run(method):
        return {
            (r["cloud"], r["seed"]): r[key]
            for r in records
            if r["method"] == method and (clouds is None or r["cloud"] in clouds)
        }

    ra, rb = by_run(a), by_run(b)
    return np.array([rb[k] / ra[k] for k in ra if k in rb])


def frame_means(records, method, clouds):
    return np.array([r["qe"] for r in records if r["method"] == method and r["cloud"] in clouds])


def claims(summary, records, max_nodes):
    lines = ["Claims of the paper (section 5.4), against these figures:", ""]
    if not all(f"Fast MS-DBL-GNG {k}" in summary for k in (1, 2, 3)):
        return "\n".join(lines + ["- (Fast MS-DBL-GNG rows missing: no claims)"]) + "\n"
    two, one, three = (summary[f"Fast MS-DBL-GNG {k}"] for k in (2, 1, 3))
    worse_one = paired(records, OURS, "Fast MS-DBL-GNG 1", "qe")
    lines.append(
        f"- *Learning twice beats once*: QE {two['qe_mean']:.5f} (twice) vs {one['qe_mean']:.5f} "
        f"(once), lower in {int(np.sum(worse_one > 1))} of {len(worse_one)} paired runs: "
        f"{'holds' if two['qe_mean'] < one['qe_mean'] else 'does not hold'}."
    )
    gain = 1 - three["qe_mean"] / two["qe_mean"]
    lines.append(
        f"- *Three times is no better than twice*: QE {three['qe_mean']:.5f} vs "
        f"{two['qe_mean']:.5f} ({-100 * gain:+.1f} %), time {three['s_mean']:.2f} s vs "
        f"{two['s_mean']:.2f} s ({three['s_mean'] / two['s_mean']:.1f}x): "
        + (
            "holds (no lower QE)."
            if gain <= 0
            else "a small gain for the extra time (the paper: 3 % lower, 'not significant')."
        )
    )
    for other in ("Standard GNG", "MS-BL-GNG", "FCM-BL-GNG", "Fast MS-BL-GNG", "DBL-GNG"):
        if other not in summary:
            continue
        o = summary[other]
        speed = paired(records, OURS, other, "seconds")
        full = o["nodes_min"] >= max_nodes
        accuracy = (
            f"more accurate {'holds' if two['qe_mean'] < o['qe_mean'] else 'does not hold'}"
            if full
            else f"more accurate not comparable ({other} stopped by its time cap with "
            f"{o['nodes_min']}-{o['nodes_max']} nodes, so its QE is that of a smaller map)"
        )
        lines.append(
            f"- *Fast MS-DBL-GNG (twice) faster and more accurate than {other}*: "
            f"{np.median(speed):.1f}x faster (median of {len(speed)} paired runs, range "
            f"{speed.min():.1f}-{speed.max():.1f}x{'' if full else '; a lower bound, capped'}); "
            f"QE {two['qe_mean']:.5f} vs {o['qe_mean']:.5f}: faster "
            f"{'holds' if speed.min() > 1 else 'does not hold'}, {accuracy}."
        )
    if "Standard GNG" in summary:  # not a claim of the paper: what three learnings buy
        std = summary["Standard GNG"]
        speed = paired(records, "Fast MS-DBL-GNG 3", "Standard GNG", "seconds")
        lines.append(
            f"- (Not a claim of the paper.) Fast MS-DBL-GNG *three times* against Standard GNG: "
            f"QE {three['qe_mean']:.5f} vs {std['qe_mean']:.5f} "
            f"({100 * (three['qe_mean'] / std['qe_mean'] - 1):+.1f} %), {np.median(speed):.1f}x "
            f"faster (median of {len(speed)} paired runs)."
        )
    return "\n".join(lines) + "\n\n" + bar(records) + "\n"


def bar(records):
    """The issue's bar, on the nine 7-Scenes frames, paired by (frame, seed) in this run."""
    frames = sorted({r["cloud"] for r in records if r["cloud"].startswith("frame-")})
    if not frames or not all(
        any(r["method"] == m for r in records) for m in (OURS, "Standard GNG", VOXEL)
    ):
        return "Bar: needs the 7-Scenes frames with Standard GNG, Fast MS-DBL-GNG 2 and Voxel 2000."
    speed = paired(records, OURS, "Standard GNG", "seconds", frames)
    sec_ours = np.mean(
        [r["seconds"] for r in records if r["method"] == OURS and r["cloud"] in frames]
    )
    sec_std = np.mean(
        [r["seconds"] for r in records if r["method"] == "Standard GNG" and r["cloud"] in frames]
    )
    qe_ours, qe_std, qe_vox = (
        frame_means(records, m, frames) for m in (OURS, "Standard GNG", VOXEL)
    )
    qe_ratio_std = paired(records, OURS, "Standard GNG", "qe", frames)
    qe_ratio_vox = paired(records, OURS, VOXEL, "qe", frames)
    fast = np.median(speed) >= 10 and sec_std / sec_ours >= 10
    lines = [
        f"**Bar** ({len(frames)} 7-Scenes frames, {len(speed)} (frame, seed) pairs, same run):",
        "",
        f"- ≥ 10x faster than Standard GNG: median paired speed-up {np.median(speed):.1f}x "
        f"(range {speed.min():.1f}-{speed.max():.1f}x, {int(np.sum(speed >= 10))} of {len(speed)} "
        f"pairs ≥ 10x), mean times {sec_std:.2f} s vs {sec_ours:.2f} s "
        f"({sec_std / sec_ours:.1f}x): "
        f"{'met' if fast else 'not met'}.",
        f"- Lower mean QE than Standard GNG: {qe_ours.mean():.5f} vs {qe_std.mean():.5f} m "
        f"({100 * (qe_ours.mean() / qe_std.mean() - 1):+.1f} %; lower in "
        f"{int(np.sum(qe_ratio_std > 1))} of {len(qe_ratio_std)} pairs): "
        f"{'met' if qe_ours.mean() < qe_std.mean() else 'not met'}.",
        f"- Lower mean QE than voxel at 2000 points: {qe_ours.mean():.5f} vs {qe_vox.mean():.5f} m "
        f"({100 * (qe_ours.mean() / qe_vox.mean() - 1):+.1f} %; lower in "
        f"{int(np.sum(qe_ratio_vox > 1))} of {len(qe_ratio_vox)} pairs): "
        f"{'met' if qe_ours.mean() < qe_vox.mean() else 'not met'}.",
        "",
        per_frame(records, frames),
    ]
    return "\n".join(lines) + "\n"


def per_frame(records, frames):
    """The bar's figures frame by frame: mean QE and time over the seeds, paired speed-up."""

    def mean(method, frame, key):
        return np.mean([r[key] for r in records if r["method"] == method and r["cloud"] == frame])

    rows = []
    for frame in frames:
        speed = paired(records, OURS, "Standard GNG", "seconds", [frame])
        rows.append(
            [
                frame,
                f"{mean('Standard GNG', frame, 'qe'):.5f}",
                f"{mean(OURS, frame, 'qe'):.5f}",
                f"{mean(VOXEL, frame, 'qe'):.5f}",
                f"{mean('Standard GNG', frame, 'seconds'):.2f}",
                f"{mean(OURS, frame, 'seconds'):.2f}",
                f"{np.median(speed):.1f}x",
            ]
        )
    header = [
        "frame",
        "QE Standard GNG",
        f"QE {OURS}",
        f"QE {VOXEL}",
        "s Standard GNG",
        f"s {OURS}",
        "median speed-up",
    ]
    return markdown_table(header, rows) + "\n"


if __name__ == "__main__":
    main()
