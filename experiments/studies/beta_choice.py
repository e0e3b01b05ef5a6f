"""Which neighbour learning rate: the paper gives beta = 0.01 (section 3.3) and 0.1 (section 5.3).

python -m experiments.studies.beta_choice --out results/beta   (--smoke: a generated room, seconds)

Fits every 7-Scenes frame cloud (voxel-downsampled at 0.01 m, as the paper's Table 4 does) with both
values and the same seeds, and reports the quantization error; prints a markdown table, writes JSON.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import jaxgng
from jaxgng._util.data import require_data_dir


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results/beta"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.smoke:
        from jaxgng.scenes.synthetic import room_cloud

        clouds = {"room": room_cloud(6000, seed=0)}
        base = jaxgng.GNGConfig(max_nodes=128, n_starts=8, n_phases=4)
        seeds = 1
    else:
        from jaxgng.baselines import voxel_downsample
        from jaxgng.io import read_cloud

        folder = require_data_dir() / "clouds/7scenes_redkitchen"
        clouds = {
            p.stem: voxel_downsample(read_cloud(p), 0.01) for p in sorted(folder.glob("*.ply"))
        }
        base = jaxgng.GNGConfig()
        seeds = args.seeds
    rows = []
    for name, points in clouds.items():
        for beta in (0.01, 0.1):
            cfg = jaxgng.GNGConfig(**{**base.__dict__, "beta": beta})
            qes = []
            for seed in range(seeds):
                start = time.perf_counter()
                nodes, _ = jaxgng.export_graph(jaxgng.fit(points, seed=seed, config=cfg))
                qes.append(jaxgng.quantization_error(points, nodes))
                print(
                    f"{name} beta={beta} seed={seed} nodes={len(nodes)} qe={qes[-1]:.5f} "
                    f"({time.perf_counter() - start:.1f} s)",
                    flush=True,
                )
            rows.append(
                {
                    "cloud": name,
                    "points": len(points),
                    "beta": beta,
                    "qe_mean": float(np.mean(qes)),
                    "qe_std": float(np.std(qes)),
                }
            )
    lines = ["| cloud | points | QE beta=0.01 (m) | QE beta=0.1 (m) |", "|---|---|---|---|"]
    for name in clouds:
        a, b = (next(r for r in rows if r["cloud"] == name and r["beta"] == v) for v in (0.01, 0.1))
        lines.append(
            f"| {name} | {a['points']} | {a['qe_mean']:.5f} ± {a['qe_std']:.5f} | "
            f"{b['qe_mean']:.5f} ± {b['qe_std']:.5f} |"
        )
    mean = {v: np.mean([r["qe_mean"] for r in rows if r["beta"] == v]) for v in (0.01, 0.1)}
    lines.append(f"| **mean** | | {mean[0.01]:.5f} | {mean[0.1]:.5f} |")
    table = "\n".join(lines)
    print(table)
    (args.out / "beta.md").write_text(table + "\n")
    (args.out / "beta.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
