"""Table 5: Fast MS-DBL-GNG on full clouds (no voxel step) against voxel and octree at 2000 points.

python experiments/table5_voxel_octree.py --runs 5 --out results/table5
python experiments/table5_voxel_octree.py --smoke   (seconds, a generated room)

The voxel size and the octree (depth, size_expand) are searched per cloud so that each keeps
2000 +- 2 % points; the time is one downsampling at the found parameter (the search is in the
JSON). Fast MS-DBL-GNG is timed after a warm-up fit of the same cloud (compilation excluded).
The quantization error is over every point of the full cloud.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import replace_section  # noqa: E402

import jaxgng  # noqa: E402
from jaxgng.baselines import octree_to_count, voxel_to_count  # noqa: E402

HERE = Path(__file__).resolve().parent


def load_clouds(args):
    if args.smoke:
        from jaxgng.synthetic import room_cloud

        return {"room": room_cloud(4000, seed=0)}
    from jaxgng.data import require_data_dir
    from jaxgng.io import read_cloud

    root = require_data_dir() / "clouds"
    paths = sorted((root / "7scenes_redkitchen").glob("frame-*.ply"))
    paths += sorted((root / "sun3d_studyroom").glob("fragment-*.ply"))
    paths.append(root / "7scenes_redkitchen_fused_world.ply")
    return {p.stem: read_cloud(p) for p in paths}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--out", type=Path, default=HERE.parent / "results" / "table5")
    parser.add_argument("--max-nodes", type=int, default=2000)
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--results-md", type=Path, default=HERE / "RESULTS.md")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be >= 1")
    cfg = jaxgng.GNGConfig(max_nodes=args.max_nodes)
    if args.smoke:
        args.runs = 1
        cfg = jaxgng.GNGConfig(max_nodes=100, n_starts=10, n_phases=4)
    args.out.mkdir(parents=True, exist_ok=True)
    target = cfg.max_nodes
    records = []
    for name, cloud in load_clouds(args).items():
        jaxgng.fit(cloud, seed=10_000, config=cfg)  # compile for this size, untimed
        for seed in range(args.runs):
            start = time.perf_counter()
            nodes, _ = jaxgng.export_graph(jaxgng.fit(cloud, seed=seed, config=cfg))
            seconds = time.perf_counter() - start
            records.append(
                dict(
                    cloud=name,
                    method="Fast MS-DBL-GNG",
                    seed=seed,
                    seconds=seconds,
                    qe=jaxgng.quantization_error(cloud, nodes),
                    nodes=len(nodes),
                )
            )
        for method, search in (("Voxel", voxel_to_count), ("Octree", octree_to_count)):
            found = search(cloud, target)
            qe = jaxgng.quantization_error(cloud, found.points)
            for seed in range(args.runs):  # deterministic: the runs repeat the timing only
                again = search.__name__ == "voxel_to_count"
                start = time.perf_counter()
                if again:
                    from jaxgng.baselines import voxel_downsample

                    voxel_downsample(cloud, found.parameter)
                else:
                    from jaxgng.baselines import octree_downsample

                    octree_downsample(cloud, *found.parameter)
                seconds = time.perf_counter() - start
                records.append(
                    dict(
                        cloud=name,
                        method=method,
                        seed=seed,
                        seconds=seconds,
                        qe=qe,
                        nodes=len(found.points),
                        parameter=str(found.parameter),
                        search_seconds=found.search_seconds,
                    )
                )
        for r in records[-3 * args.runs :: args.runs]:
            print(
                f"{name} {r['method']}: qe {r['qe']:.5f} {r['seconds']:.3f} s {r['nodes']} points",
                flush=True,
            )
    summary = {}
    for method in ("Voxel", "Octree", "Fast MS-DBL-GNG"):
        rows = [r for r in records if r["method"] == method]
        qe, sec = np.array([r["qe"] for r in rows]), np.array([r["seconds"] for r in rows])
        summary[method] = dict(
            qe_mean=qe.mean(), qe_std=qe.std(), s_mean=sec.mean(), s_std=sec.std()
        )
    clouds = sorted({r["cloud"] for r in records})
    lines = [
        f"## Table 5: full clouds, no voxel step ({len(clouds)} clouds, {args.runs} runs; "
        f"{target} points / nodes)",
        "",
        "| method | quantization error (m) | time (s) |",
        "|---|---|---|",
    ]
    for method, s in summary.items():
        lines.append(
            f"| {method} | {s['qe_mean']:.5f} +- {s['qe_std']:.5f} | "
            f"{s['s_mean']:.3f} +- {s['s_std']:.3f} |"
        )
    md = "\n".join(lines) + "\n"
    gng = summary["Fast MS-DBL-GNG"]
    claim = "\n".join(
        f"- *Lower QE than {m}*: {gng['qe_mean']:.5f} vs {summary[m]['qe_mean']:.5f}: "
        f"{'holds' if gng['qe_mean'] < summary[m]['qe_mean'] else 'does not hold'}."
        for m in ("Voxel", "Octree")
    )
    print(md)
    (args.out / "table5.json").write_text(
        json.dumps(dict(records=records, summary=summary), indent=1)
    )
    (args.out / "table5.md").write_text(md)
    plot(summary, args.out / "table5_qe_time.png")
    if not args.smoke:
        replace_section(args.results_md, "table5", md + "\n" + claim + "\n")


def plot(summary, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for method, s in summary.items():
        ax.errorbar(max(s["s_mean"], 1e-4), s["qe_mean"], yerr=s["qe_std"], fmt="o", label=method)
    ax.set_xscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("quantization error (m)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
