"""The core's open choices measured: eq. 19's node error and the "fresh node" exemption.

python -m experiments.studies.core_choices --out results/core_choices   (--smoke: a room)

Fits the nine 7-Scenes frame clouds and the two SUN3D fragments (voxel-downsampled at 0.01 m, as
the paper's Table 4 does) with each variant and the same seeds, and reports the quantization error
(eq. 36), the node count and the epochs. Variants:

- ``paper``: eq. 19 as printed, ``alpha * d^2``; no exemption (the paper).
- ``distance``: ``alpha * d`` (``node_error="distance"``, ``error_eps=0``).
- ``sqrt_eps``: ``alpha * sqrt(d^2 + 1e-4)``, the authors' 2-D DBL-GNG code (jaxgng <= 0.1.0).
- ``paper_spare`` / ``sqrt_eps_spare`` / ``distance_spare``: the same with new nodes spared the
  next eq.-29 deletion.

Each variant runs in its own subprocess (its records in ``OUT/VARIANT/``): one process that
compiles every variant for every size bucket (~60 XLA:CPU compilations) has failed with "LLVM
ERROR: Unable to allocate section memory". The parent then merges the records, prints a markdown
table and writes ``OUT/core_choices.{md,json}``. A child writes its JSON after every fit
(``--resume`` continues a run; the fits go seed by seed, so an interrupted run covers every cloud
with fewer seeds).
"""

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import jaxgng
from experiments._shared import ROOT
from experiments._shared.results import (
    load_records,
    markdown_table,
    save_records,
    write_text_atomic,
)
from jaxgng._util.data import require_data_dir

VARIANTS = {
    "paper": dict(node_error="squared", spare_new_nodes=False),
    "distance": dict(node_error="distance", error_eps=0.0, spare_new_nodes=False),
    "sqrt_eps": dict(node_error="distance", error_eps=1e-4, spare_new_nodes=False),
    "paper_spare": dict(node_error="squared", spare_new_nodes=True),
    "sqrt_eps_spare": dict(node_error="distance", error_eps=1e-4, spare_new_nodes=True),
    "distance_spare": dict(node_error="distance", error_eps=0.0, spare_new_nodes=True),
}


def clouds(smoke: bool) -> dict:
    if smoke:
        from jaxgng.scenes.synthetic import room_cloud

        return {"room": room_cloud(6000, seed=0)}
    from jaxgng.baselines import voxel_downsample
    from jaxgng.io import read_cloud

    root = require_data_dir() / "clouds"
    paths = sorted((root / "7scenes_redkitchen").glob("*.ply"))
    paths += sorted((root / "sun3d_studyroom").glob("fragment-*.ply"))
    return {p.stem: voxel_downsample(read_cloud(p), 0.01) for p in paths}


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results/core_choices"))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--variants", default=None, help="default: all (--smoke: two)")
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    chosen = args.variants or ("paper,distance" if args.smoke else ",".join(VARIANTS))
    variants = chosen.split(",")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown variants {unknown}; choose from {sorted(VARIANTS)}")
    if len(variants) > 1:
        run_children(args, variants)
        return
    base = (
        jaxgng.GNGConfig(max_nodes=128, n_starts=8, n_phases=4)
        if args.smoke
        else jaxgng.GNGConfig()
    )
    seeds = 1 if args.smoke else args.seeds
    settings = dict(smoke=args.smoke, seeds=seeds, variants=variants)
    path = args.out / "core_choices.json"
    records = load_records(path, args.resume, settings)
    done = {(r["cloud"], r["variant"], r["seed"]) for r in records}
    data = clouds(args.smoke)
    # Seed-major, so that an interrupted run still covers every cloud and variant.
    for seed in range(seeds):
        for name, points in data.items():
            for variant in variants:
                if (name, variant, seed) in done:
                    continue
                cfg = dataclasses.replace(base, **VARIANTS[variant])
                start = time.perf_counter()
                state, info = jaxgng.fit(points, seed=seed, config=cfg, return_info=True)
                seconds = time.perf_counter() - start
                graph, _ = jaxgng.export_graph(state)
                qe = jaxgng.quantization_error(points, graph)
                records.append(
                    dict(
                        cloud=name,
                        points=len(points),
                        variant=variant,
                        seed=seed,
                        qe=qe,
                        nodes=int(info.nodes),
                        epochs=int(info.epochs),
                        seconds=seconds,
                    )
                )
                print(
                    f"seed {seed} {name} {variant}: QE {qe:.5f} nodes {int(info.nodes)} "
                    f"epochs {int(info.epochs)} ({seconds:.1f} s)",
                    flush=True,
                )
                save_records(path, settings, records)
    table = report(records, variants, list(data))
    print(table)
    write_text_atomic(args.out / "core_choices.md", table + "\n")


def run_children(args, variants: list[str]) -> None:
    """Fit each variant in a fresh process, then merge their records into one table."""
    records, names = [], []
    for variant in variants:
        command = [sys.executable, "-m", __spec__.name, "--variants", variant, "--out"]
        command += [str((args.out / variant).resolve()), "--seeds", str(args.seeds)]
        command += ["--smoke"] * args.smoke + ["--resume"] * args.resume
        print(f"--- {variant}", flush=True)
        subprocess.run(command, check=True, cwd=ROOT)
        saved = json.loads((args.out / variant / "core_choices.json").read_text())
        records += saved["records"]
        names += [r["cloud"] for r in saved["records"]]
    settings = dict(smoke=args.smoke, seeds=1 if args.smoke else args.seeds, variants=variants)
    save_records(args.out / "core_choices.json", settings, records)
    table = report(records, variants, list(dict.fromkeys(names)))
    print(table)
    write_text_atomic(args.out / "core_choices.md", table + "\n")


def report(records, variants, names) -> str:
    """Per cloud: QE mean ± std (m) of each variant over its seeds; then means over clouds."""
    by = {}
    for r in records:
        by.setdefault((r["cloud"], r["variant"]), []).append(r)
    names = [n for n in names if all((n, v) in by for v in variants)]
    rows = []
    for name in names:
        row = [name, str(by[(name, variants[0])][0]["points"])]
        for v in variants:
            qe = [r["qe"] for r in by[(name, v)]]
            row.append(f"{np.mean(qe):.5f} ± {np.std(qe):.5f} ({len(qe)})")
        rows.append(row)

    def over_clouds(field, fmt):
        return [
            fmt(np.mean([np.mean([r[field] for r in by[(n, v)]]) for n in names])) for v in variants
        ]

    nodes = [
        f"{min(r['nodes'] for n in names for r in by[(n, v)])}–"
        f"{max(r['nodes'] for n in names for r in by[(n, v)])}"
        for v in variants
    ]
    rows.append(["**mean QE (m)**", ""] + over_clouds("qe", "{:.5f}".format))
    rows.append(["nodes (min–max)", ""] + nodes)
    rows.append(["epochs (mean)", ""] + over_clouds("epochs", "{:.2f}".format))
    rows.append(["fit s (mean)", ""] + over_clouds("seconds", "{:.2f}".format))
    return markdown_table(["cloud", "points"] + [f"{v} (seeds)" for v in variants], rows)


if __name__ == "__main__":
    main()
