"""Speed of ``jaxgng.assign`` (exact nearest node of every point) against a brute-force search.

python -m experiments.bench.bench_assign --out results/bench_assign     (--smoke: a generated room)

On the fused 7-Scenes cloud (1,087,409 points) with a 2000-node map: ``--nodes voxel`` (default,
seconds to make) takes Open3D's voxel downsampling searched to 2000 points, which lies on the
surfaces as a map's nodes do; ``--nodes fit`` fits a Fast MS-DBL-GNG map (minutes on a loaded
machine). Times ``--repeats`` warm calls (median, after one that compiles) of ``jaxgng.assign``,
``jaxgng.quantization_error`` (the same kernel) and of the brute-force XLA search that
``quantization_error`` used before (every point against every node, in chunks), checks that
assign's indices and distances equal the brute force's, prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from experiments._shared.results import markdown_table, write_text_atomic

TARGET_S = 0.5  # the target for 1,087,409 points x 2000 nodes, warm


@functools.cache
def _brute_kernel():
    import jax
    import jax.numpy as jnp
    from jax import lax

    @jax.jit
    def brute(chunks, nodes):
        def one(chunk):
            d = sum((chunk[:, k, None] - nodes[None, :, k]) ** 2 for k in range(3))
            best = jnp.min(d, axis=1)
            columns = jnp.arange(nodes.shape[0], dtype=jnp.int32)[None, :]
            first = jnp.min(jnp.where(d == best[:, None], columns, nodes.shape[0]), axis=1)
            return first, jnp.sqrt(best)

        return lax.map(one, chunks)

    return brute


def brute_force(points: np.ndarray, nodes: np.ndarray):
    """Every point against every node, 2048 points at a time: i32[D], f32[D]."""
    n = len(points)
    padded = np.zeros((-(-n // 2048) * 2048, 3), np.float32)
    padded[:n] = points
    index, distance = _brute_kernel()(padded.reshape(-1, 2048, 3), nodes)
    return np.asarray(index).reshape(-1)[:n], np.asarray(distance).reshape(-1)[:n]


def median_seconds(fn, repeats: int) -> tuple[float, list[float]]:
    fn()  # compiles
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results/bench_assign"))
    parser.add_argument("--nodes", choices=("voxel", "fit"), default="voxel")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()

    import jaxgng

    if args.smoke:
        from jaxgng.scenes.synthetic import room_cloud

        cloud, name, n_nodes = room_cloud(50_000, seed=0), "room (smoke)", 300
    else:
        from jaxgng._util.data import require_data_dir
        from jaxgng.io import read_cloud

        path = require_data_dir() / "clouds" / "7scenes_redkitchen_fused_world.ply"
        cloud, name, n_nodes = read_cloud(path), path.stem, 2000
    load_start = os.getloadavg()
    if args.nodes == "fit":
        config = jaxgng.GNGConfig(max_nodes=n_nodes, n_starts=min(50, n_nodes // 4))
        nodes = jaxgng.export_graph(jaxgng.fit(cloud, seed=0, config=config))[0][:, :3]
    else:
        from jaxgng.baselines import voxel_to_count

        nodes = voxel_to_count(cloud, n_nodes).points[:, :3]
    points = np.ascontiguousarray(cloud[:, :3])
    nodes = np.ascontiguousarray(nodes, dtype=np.float32)

    assign_s, assign_all = median_seconds(lambda: jaxgng.assign(points, nodes), args.repeats)
    qe_s, _ = median_seconds(lambda: jaxgng.quantization_error(points, nodes), args.repeats)
    brute_s, brute_all = median_seconds(lambda: brute_force(points, nodes), args.repeats)
    index, distance = jaxgng.assign(points, nodes)
    want_index, want_distance = brute_force(points, nodes)
    row = dict(
        cloud=name,
        points=len(points),
        nodes=len(nodes),
        node_source=args.nodes,
        assign_s=assign_s,
        assign_s_all=assign_all,
        quantization_error_s=qe_s,
        brute_force_s=brute_s,
        brute_force_s_all=brute_all,
        speedup=brute_s / assign_s,
        same_index=bool(np.array_equal(index, want_index)),
        same_distance=bool(np.array_equal(distance, want_distance)),
        target_s=TARGET_S,
        load_start=load_start,
        load_end=os.getloadavg(),
        cpus=os.cpu_count(),
    )
    header = ["cloud", "points", "nodes", "assign s", "QE s", "brute force s", "speed-up"]
    header += ["same index / distance", "target s", "load (1 min) start / end"]
    table = markdown_table(
        header,
        [
            [
                name,
                f"{len(points):,}",
                f"{len(nodes)} ({args.nodes})",
                f"{assign_s:.3f}",
                f"{qe_s:.3f}",
                f"{brute_s:.3f}",
                f"{row['speedup']:.1f}x",
                f"{row['same_index']} / {row['same_distance']}",
                f"{TARGET_S}",
                f"{load_start[0]:.1f} / {row['load_end'][0]:.1f}",
            ]
        ],
    )
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "bench_assign.md", table + "\n")
    write_text_atomic(args.out / "bench_assign.json", json.dumps(row, indent=1))
    print(f"wrote {args.out / 'bench_assign.md'} and .json")
    if not (row["same_index"] and row["same_distance"]):
        sys.exit("assign disagrees with the brute-force search")


if __name__ == "__main__":
    main()
