"""Small clouds: does the fit reach max_nodes, and what does GNGConfig.min_batch_ratio change?

python -m experiments.studies.small_clouds --out results/small_clouds   (--smoke: a sheet)

Random subsets of frame-000999 (20k, 50k, 100k points) and the whole frame (293,525 points) are
fitted with the paper's rule (``min_batch_ratio=0``: every mini-batch learned) and with jaxgng's
default (``min_batch_ratio=1``: a batch of fewer points than nodes is skipped), 3 seeds each.
Reports nodes, epochs, QE (eq. 36) and whether the two maps are bit-identical (they must be on
clouds whose smallest phase holds more points than ``max_nodes``). Prints a markdown table and
writes JSON.
"""

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import numpy as np

import jaxgng
from experiments._shared.results import markdown_table
from jaxgng._util.data import require_data_dir


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results/small_clouds"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.smoke:
        from jaxgng.scenes.synthetic import room_cloud

        cloud = room_cloud(20000, seed=0)
        sizes, base, seeds = [2000, 20000], jaxgng.GNGConfig(max_nodes=200, n_starts=5), 1
    else:
        from jaxgng.io import read_cloud

        cloud = read_cloud(require_data_dir() / "clouds/7scenes_redkitchen/frame-000999.ply")
        sizes, base, seeds = [20_000, 50_000, 100_000, len(cloud)], jaxgng.GNGConfig(), args.seeds
    rules = {"paper (ratio 0)": 0.0, "jaxgng (ratio 1)": 1.0}
    records = []
    rng = np.random.default_rng(0)
    for size in sizes:
        points = cloud if size == len(cloud) else cloud[rng.choice(len(cloud), size, replace=False)]
        for seed in range(seeds):
            maps = {}
            for rule, ratio in rules.items():
                cfg = dataclasses.replace(base, min_batch_ratio=ratio)
                state, info = jaxgng.fit(points, seed=seed, config=cfg, return_info=True)
                maps[rule] = state
                nodes, _ = jaxgng.export_graph(state)
                records.append(
                    dict(
                        points=size,
                        seed=seed,
                        rule=rule,
                        nodes=int(info.nodes),
                        epochs=int(info.epochs),
                        qe=jaxgng.quantization_error(points, nodes),
                    )
                )
                print(records[-1], flush=True)
            same = all(
                np.array_equal(a, b)
                for a, b in zip(*(jax.tree_util.tree_leaves(m) for m in maps.values()))
            )
            for r in records[-len(rules) :]:
                r["identical_maps"] = same
    rows = []
    for size in sizes:
        for rule in rules:
            rs = [r for r in records if r["points"] == size and r["rule"] == rule]
            rows.append(
                [
                    f"{size:,}",
                    rule,
                    ", ".join(str(r["nodes"]) for r in rs),
                    ", ".join(str(r["epochs"]) for r in rs),
                    f"{np.mean([r['qe'] for r in rs]):.5f}",
                    "yes" if all(r["identical_maps"] for r in rs) else "no",
                ]
            )
    header = ["points", "rule", "nodes (per seed)", "epochs", "QE (m, mean)", "maps identical"]
    table = markdown_table(header, rows)
    print(table)
    (args.out / "small_clouds.md").write_text(table + "\n")
    (args.out / "small_clouds.json").write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
