"""Fit a map of a generated coloured room and draw it: python examples/quickstart.py --out out"""

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import jaxgng
from jaxgng.scenes.synthetic import room_cloud


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("out"))
    parser.add_argument("--points", type=int, default=60_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    cloud = room_cloud(args.points, seed=args.seed)
    start = time.perf_counter()
    state = jaxgng.fit(cloud, seed=args.seed)
    nodes, edges = jaxgng.export_graph(state)
    seconds = time.perf_counter() - start
    qe = jaxgng.quantization_error(cloud, nodes)
    print(
        f"{len(cloud)} points -> {len(nodes)} nodes, {len(edges)} edges in {seconds:.1f} s "
        f"(with compilation); quantization error {100 * qe:.2f} cm"
    )

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    segments = nodes[edges][:, :, :3]
    for a, b in segments:
        ax.plot(*np.stack([a, b]).T, color="0.4", linewidth=0.3)
    ax.scatter(*nodes[:, :3].T, c=np.clip(nodes[:, 3:], 0, 1), s=4)
    ax.set_title(f"Fast MS-DBL-GNG: {len(nodes)} nodes")
    ax.set_box_aspect(np.ptp(nodes[:, :3], axis=0))
    fig.savefig(args.out / "map.png", dpi=120)
    print(f"wrote {args.out / 'map.png'}")


if __name__ == "__main__":
    main()
