"""Table 5: Fast MS-DBL-GNG on full clouds (no voxel step) against voxel and octree at 2000 points.

python -m experiments.paper.table5_voxel_octree --runs 5 --out results/table5 [--resume]
    (or with --report-only: the tables again from the JSON, no fits)
python -m experiments.paper.table5_voxel_octree --smoke   (seconds, a generated room)

The voxel size and the octree (depth, size_expand) are searched per cloud so that each keeps
2000 +- 2 % points; the time is one downsampling at the found parameter (the search is in the
JSON). Fast MS-DBL-GNG is timed after a warm-up fit of the same cloud (compilation excluded).
The quantization error is over every point of the full cloud. The JSON is rewritten after every
cloud; ``--resume`` skips the clouds it already holds (same settings only), ``--report-only``
rebuilds the tables from it without fitting.
"""

import argparse
import sys
import time
from pathlib import Path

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
    octree_downsample,
    octree_to_count,
    voxel_downsample,
    voxel_to_count,
)

METHODS = ("Voxel", "Octree", "Fast MS-DBL-GNG")


def cloud_paths(smoke: bool) -> dict:
    if smoke:
        return {"room": None}
    from jaxgng._util.data import require_data_dir

    root = require_data_dir() / "clouds"
    paths = sorted((root / "7scenes_redkitchen").glob("frame-*.ply"))
    paths += sorted((root / "sun3d_studyroom").glob("fragment-*.ply"))
    paths.append(root / "7scenes_redkitchen_fused_world.ply")
    return {p.stem: p for p in paths}


def read(path):
    if path is None:
        from jaxgng.scenes.synthetic import room_cloud

        return room_cloud(4000, seed=0)
    from jaxgng.io import read_cloud

    return read_cloud(path)


def run_cloud(name, cloud, cfg, runs):
    """The records of one cloud: ``runs`` seeded fits, and ``runs`` timings of each downsampler."""
    records = []
    jaxgng.fit(cloud, seed=10_000, config=cfg)  # compile for this size, untimed
    for seed in range(runs):
        start = time.perf_counter()
        nodes, _ = jaxgng.export_graph(jaxgng.fit(cloud, seed=seed, config=cfg))
        seconds = time.perf_counter() - start
        records.append(
            dict(
                cloud=name,
                points=len(cloud),
                method="Fast MS-DBL-GNG",
                seed=seed,
                seconds=seconds,
                qe=jaxgng.quantization_error(cloud, nodes),
                nodes=len(nodes),
            )
        )
    for method, search, downsample in (
        ("Voxel", voxel_to_count, voxel_downsample),
        ("Octree", octree_to_count, octree_downsample),
    ):
        records += downsample_records(
            name, cloud, method, search, downsample, cfg.max_nodes, range(runs)
        )
    return records


def main():
    parser = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "table5")
    parser.add_argument("--max-nodes", type=int, default=2000)
    parser.add_argument("--resume", action="store_true", help="skip clouds in the JSON")
    parser.add_argument(
        "--report-only", action="store_true", help="no fits: the tables from the JSON"
    )
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--results-md", type=Path, default=EXPERIMENTS / "RESULTS.md")
    args = parser.parse_args()
    started, load_at_start = time.perf_counter(), load_average()
    if args.runs < 1:
        parser.error("--runs must be >= 1")
    cfg = jaxgng.GNGConfig(max_nodes=args.max_nodes)
    if args.smoke:
        args.runs = 1
        cfg = jaxgng.GNGConfig(max_nodes=100, n_starts=10, n_phases=4)
    args.out.mkdir(parents=True, exist_ok=True)
    json_path = args.out / "table5.json"
    settings = dict(runs=args.runs, max_nodes=cfg.max_nodes, smoke=args.smoke)
    try:
        records = load_records(json_path, args.resume or args.report_only, settings)
    except ValueError as err:
        parser.error(str(err))
    paths = cloud_paths(args.smoke)
    for name, path in paths.items():
        if args.report_only:
            break
        if any(r["cloud"] == name for r in records):
            print(f"{name}: in {json_path}, skipped (--resume)", flush=True)
            continue
        new = run_cloud(name, read(path), cfg, args.runs)
        records += new
        save_records(json_path, settings, records)
        for r in new[:: args.runs]:
            print(
                f"{name} {r['method']}: qe {r['qe']:.5f} {r['seconds']:.3f} s {r['nodes']} points",
                flush=True,
            )
    clouds = [c for c in paths if any(r["cloud"] == c for r in records)]
    if not clouds:
        parser.error(f"no records in {json_path}")
    summary = summarise(records, METHODS)
    rows = [
        [m, f"{s['qe_mean']:.5f} +- {s['qe_std']:.5f}", f"{s['s_mean']:.3f} +- {s['s_std']:.3f}"]
        for m, s in summary.items()
    ]
    md = (
        f"## Table 5: full clouds, no voxel step ({len(clouds)} clouds, {args.runs} runs; "
        f"{cfg.max_nodes} points / nodes)\n\n"
        + markdown_table(["method", "quantization error (m)", "time (s)"], rows)
        + "\n\nPer cloud (mean over the runs):\n\n"
        + per_cloud(records, clouds)
        + "\n"
    )
    gng = summary["Fast MS-DBL-GNG"]
    claim = "\n".join(
        f"- *Lower QE than {m}*: {gng['qe_mean']:.5f} vs {summary[m]['qe_mean']:.5f} "
        f"(lower on {lower_count(records, m)} of {len(clouds)} clouds): "
        f"{'holds' if gng['qe_mean'] < summary[m]['qe_mean'] else 'does not hold'}."
        for m in ("Voxel", "Octree")
    )
    print(md)
    save_records(json_path, settings, records, summary=summary)
    write_text_atomic(args.out / "table5.md", md)
    plot_qe_time(summary, args.out / "table5_qe_time.png")
    if not args.smoke:
        command = "python -m experiments.paper.table5_voxel_octree " + " ".join(sys.argv[1:])
        ran = provenance(command.strip(), load_at_start, time.perf_counter() - started)
        replace_section(args.results_md, "table5", f"{ran}\n\n{md}\n{claim}\n")


def per_cloud(records, clouds):
    def mean(cloud, method, key):
        return np.mean([r[key] for r in records if r["cloud"] == cloud and r["method"] == method])

    rows = [
        [c, next(r["points"] for r in records if r["cloud"] == c)]
        + [f"{mean(c, m, 'qe'):.5f}" for m in METHODS]
        + [f"{mean(c, m, 'seconds'):.3f}" for m in METHODS]
        for c in clouds
    ]
    header = ["cloud", "points", *(f"QE {m}" for m in METHODS), *(f"s {m}" for m in METHODS)]
    return markdown_table(header, rows)


def lower_count(records, other):
    """Clouds where the mean QE of Fast MS-DBL-GNG is below ``other``'s."""

    def mean(cloud, method):
        qe = [r["qe"] for r in records if r["cloud"] == cloud and r["method"] == method]
        return sum(qe) / len(qe)

    clouds = {r["cloud"] for r in records}
    return sum(mean(c, "Fast MS-DBL-GNG") < mean(c, other) for c in clouds)


if __name__ == "__main__":
    main()
