"""Table 4: GNG methods on real clouds (voxel 0.01 first): quantization error and fit time.

python experiments/table4_gng_methods.py --runs 5 --out results/table4
python experiments/table4_gng_methods.py --smoke   (seconds, a generated room)

Times are wall-clock seconds of one fit after a warm-up fit of the same cloud (compilation
excluded), on this machine's CPU. Every method stops when the node count at the end of an epoch
reaches max_nodes, or at --time-cap seconds (then the table says how many nodes it reached:
FCM-BL-GNG adds one node per pass over the cloud and needs far more than the default cap).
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
from jaxgng.baselines import (  # noqa: E402
    BatchGNGConfig,
    FCMBLGNGConfig,
    StandardGNGConfig,
    dbl_gng,
    fast_ms_bl_gng,
    fcm_bl_gng,
    ms_bl_gng,
    standard_gng,
    voxel_downsample,
)

HERE = Path(__file__).resolve().parent


def methods(max_nodes, cap, smoke):
    base = dict(max_nodes=max_nodes)
    if smoke:
        base.update(n_starts=10, n_phases=4)
    fit_cfg = {k: jaxgng.GNGConfig(learnings_per_phase=k, **base) for k in (1, 2, 3)}
    std_cfg = StandardGNGConfig(max_nodes=max_nodes)
    dbl_cfg = jaxgng.GNGConfig(**base)
    batch_cfg = BatchGNGConfig(max_nodes=max_nodes, n_scales=4 if smoke else 6)
    fcm_cfg = FCMBLGNGConfig(max_nodes=max_nodes)
    # warm=True: a run that only compiles (one epoch for the baselines, a whole fit for fit).
    table = {
        "Standard GNG": lambda c, s, warm=False: standard_gng(
            c, seed=s, config=std_cfg, time_limit_s=0 if warm else cap
        ),
        "DBL-GNG": lambda c, s, warm=False: dbl_gng(
            c, seed=s, config=dbl_cfg, time_limit_s=0 if warm else cap
        ),
        # One epoch compiles FCM-BL-GNG; the multi-scale ones compile one program per scale,
        # so their warm-up is a whole (capped) run.
        "FCM-BL-GNG": lambda c, s, warm=False: fcm_bl_gng(
            c, seed=s, config=fcm_cfg, time_limit_s=0 if warm else cap
        ),
        "MS-BL-GNG": lambda c, s, warm=False: ms_bl_gng(
            c, seed=s, config=batch_cfg, time_limit_s=cap
        ),
        "Fast MS-BL-GNG": lambda c, s, warm=False: fast_ms_bl_gng(
            c, seed=s, config=batch_cfg, time_limit_s=cap
        ),
    }
    for k, cfg in fit_cfg.items():
        table[f"Fast MS-DBL-GNG {k}"] = lambda c, s, warm=False, cfg=cfg: jaxgng.fit(
            c, seed=s, config=cfg
        )
    return table


def load_clouds(args):
    if args.smoke:
        from jaxgng.synthetic import room_cloud

        return {"room": room_cloud(4000, seed=0)}
    from jaxgng.data import require_data_dir
    from jaxgng.io import read_cloud

    root = require_data_dir() / "clouds"
    paths = sorted((root / "7scenes_redkitchen").glob("frame-*.ply"))
    if not args.frames_only:
        paths += sorted((root / "sun3d_studyroom").glob("fragment-*.ply"))
    return {p.stem: voxel_downsample(read_cloud(p), 0.01) for p in paths}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--out", type=Path, default=HERE.parent / "results" / "table4")
    parser.add_argument("--max-nodes", type=int, default=2000)
    parser.add_argument("--time-cap", type=float, default=120.0, help="seconds per fit")
    parser.add_argument("--frames-only", action="store_true", help="the 7-Scenes frames only")
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--results-md", type=Path, default=HERE / "RESULTS.md")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be >= 1")
    if args.smoke:
        args.runs, args.max_nodes = 1, 100
    args.out.mkdir(parents=True, exist_ok=True)

    clouds = load_clouds(args)
    table = methods(args.max_nodes, args.time_cap, args.smoke)
    records = []
    for name, cloud in clouds.items():
        for method, run in table.items():
            run(cloud, 10_000, warm=True)  # compile for this cloud size, untimed
            for seed in range(args.runs):
                start = time.perf_counter()
                state = run(cloud, seed)
                nodes, edges = jaxgng.export_graph(state)
                seconds = time.perf_counter() - start
                qe = jaxgng.quantization_error(cloud, nodes)
                records.append(
                    dict(
                        cloud=name,
                        points=len(cloud),
                        method=method,
                        seed=seed,
                        qe=qe,
                        seconds=seconds,
                        nodes=len(nodes),
                        edges=len(edges),
                    )
                )
                print(
                    f"{name} {method} seed {seed}: qe {qe:.5f} {seconds:.2f} s {len(nodes)} nodes",
                    flush=True,
                )
    summary = summarise(records, table)
    md = markdown(summary, args, clouds)
    print(md)
    (args.out / "table4.json").write_text(
        json.dumps(dict(records=records, summary=summary), indent=1)
    )
    (args.out / "table4.md").write_text(md)
    plot(summary, args.out / "table4_qe_time.png")
    if not args.smoke:
        replace_section(args.results_md, "table4", md + "\n" + claims(summary, records))


def summarise(records, table):
    out = {}
    for method in table:
        rows = [r for r in records if r["method"] == method]
        qe = np.array([r["qe"] for r in rows])
        sec = np.array([r["seconds"] for r in rows])
        out[method] = dict(
            qe_mean=qe.mean(),
            qe_std=qe.std(),
            s_mean=sec.mean(),
            s_std=sec.std(),
            nodes_min=min(r["nodes"] for r in rows),
            n=len(rows),
        )
    return out


def markdown(summary, args, clouds):
    lines = [
        f"## Table 4: GNG methods ({len(clouds)} clouds voxelised at 0.01, {args.runs} seeded "
        f"runs each; mean +- std over all runs; time cap {args.time_cap:g} s per fit)",
        "",
        "| method | quantization error (m) | time (s) | fewest nodes |",
        "|---|---|---|---|",
    ]
    for method, s in summary.items():
        lines.append(
            f"| {method} | {s['qe_mean']:.5f} +- {s['qe_std']:.5f} | "
            f"{s['s_mean']:.2f} +- {s['s_std']:.2f} | {s['nodes_min']} |"
        )
    return "\n".join(lines) + "\n"


def claims(summary, records):
    def paired(a, b, key):
        ra = {(r["cloud"], r["seed"]): r[key] for r in records if r["method"] == a}
        rb = {(r["cloud"], r["seed"]): r[key] for r in records if r["method"] == b}
        return np.array([rb[k] / ra[k] for k in ra if k in rb])

    two, one, three = (summary[f"Fast MS-DBL-GNG {k}"] for k in (2, 1, 3))
    lines = ["Claims of the paper (section 5.4), against these figures:", ""]
    verdict = "holds" if two["qe_mean"] < one["qe_mean"] else "does not hold"
    lines.append(
        f"- *Learning twice beats once*: QE {two['qe_mean']:.5f} (twice) vs "
        f"{one['qe_mean']:.5f} (once): {verdict}."
    )
    lines.append(
        f"- *Three times is no better than twice*: QE {three['qe_mean']:.5f} vs "
        f"{two['qe_mean']:.5f}, time {three['s_mean']:.2f} s vs {two['s_mean']:.2f} s."
    )
    for other in ("Standard GNG", "FCM-BL-GNG", "MS-BL-GNG", "Fast MS-BL-GNG", "DBL-GNG"):
        o = summary[other]
        speed = paired("Fast MS-DBL-GNG 2", other, "seconds")
        lines.append(
            f"- *Fast MS-DBL-GNG (twice) faster and more accurate than {other}*: "
            f"{np.median(speed):.1f}x faster (median of paired runs, range {speed.min():.1f}-"
            f"{speed.max():.1f}x); QE {two['qe_mean']:.5f} vs {o['qe_mean']:.5f}: faster "
            f"{'holds' if speed.min() > 1 else 'does not hold'}, more accurate "
            f"{'holds' if two['qe_mean'] < o['qe_mean'] else 'does not hold'}."
        )
    return "\n".join(lines) + "\n"


def plot(summary, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for method, s in summary.items():
        ax.errorbar(
            s["s_mean"], s["qe_mean"], xerr=s["s_std"], yerr=s["qe_std"], fmt="o", label=method
        )
    ax.set_xscale("log")
    ax.set_xlabel("fit time (s)")
    ax.set_ylabel("quantization error (m)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
