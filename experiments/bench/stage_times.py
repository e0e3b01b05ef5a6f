"""Where one warm fit's time goes: the initialisation, each epoch's shuffle and each phase.

python -m experiments.bench.stage_times CLOUD.ply --out results/stages   (--smoke: a room)

Runs ``fit``'s jitted units one by one, blocking after each, for one compiling fit and then
``--repeats`` timed fits with other seeds (the median per stage is reported), in one process.
The map is the one ``jaxgng.fit`` gives for that seed (the same units in the same order); its
quantization error (eq. 36) is printed beside the times. Prints a markdown table, writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("JAXGNG_CACHE_DIR", "off")  # time compiling honestly if asked to

import jax
import jax.numpy as jnp

import jaxgng
from jaxgng.gng import fitting


def stages(points, cfg, seed) -> tuple[list[tuple[str, float]], jaxgng.GNGState]:
    padded, mask = jaxgng.pad_clouds([points], length=jaxgng.bucket_length(len(points)))
    points_j, valid = jnp.asarray(padded[0]), jnp.asarray(mask[0])
    key = jax.random.key(seed)
    rows = []

    def timed(name, fn, *args, **kwargs):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kwargs))
        rows.append((name, time.perf_counter() - start))
        return out

    points_j, valid, state, regions, per_region = timed(
        "initialise", fitting._start_jit, points_j, valid, key, cfg=cfg
    )
    for epoch in range(1, cfg.max_epochs + 1):
        batch_rows, prune = timed(
            f"epoch {epoch} shuffle", fitting._epoch_inputs, regions, per_region, key, epoch, cfg
        )
        for phase in range(1, cfg.n_phases + 1):
            state = timed(
                f"epoch {epoch} phase {phase}",
                fitting._phase_jit,
                *(state, points_j, batch_rows, per_region, prune, epoch, phase),
                cfg=cfg,
            )
        if int(state.n_active()) >= cfg.max_nodes:
            break
    return rows, state


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("cloud", nargs="?", help="a .ply/.npz cloud (omit with --smoke)")
    parser.add_argument("--out", type=Path, default=Path("results/stages"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    if args.smoke:
        from jaxgng.scenes.synthetic import room_cloud

        points, name = room_cloud(12_000, seed=0), "room (smoke)"
        cfg = jaxgng.GNGConfig(max_nodes=256, n_starts=8, n_phases=4)
    elif args.cloud:
        from jaxgng.io import read_cloud

        points, name = read_cloud(args.cloud), Path(args.cloud).stem
        cfg = jaxgng.GNGConfig()
    else:
        parser.error("give a cloud, or --smoke")
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    first, _ = stages(points, cfg, seed=0)  # compiles
    runs = [stages(points, cfg, seed=seed) for seed in range(1, args.repeats + 1)]
    names = [n for n, _ in runs[0][0]]
    per_stage = {n: statistics.median(dict(rows).get(n, 0.0) for rows, _ in runs) for n in names}
    totals = [sum(s for _, s in rows) for rows, _ in runs]
    nodes, _ = jaxgng.export_graph(runs[-1][1])
    qe = jaxgng.quantization_error(points, nodes)
    load = os.getloadavg()[0]
    lines = [
        f"{name}: {len(points):,} points, median of {args.repeats} warm fits "
        f"{statistics.median(totals):.2f} s (first fit, compiling: "
        f"{sum(s for _, s in first):.1f} s), "
        f"QE {100 * qe:.4f} cm with {len(nodes)} nodes, load {load:.2f}",
        "",
        "| stage | seconds (median) |",
        "|---|---|",
    ]
    lines += [f"| {n} | {s:.3f} |" for n, s in per_stage.items()]
    markdown = "\n".join(lines)
    print(markdown)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = name.replace(" ", "_").replace("(", "").replace(")", "")
    record = dict(
        cloud=name,
        points=len(points),
        fit_s=totals,
        stages_s=per_stage,
        first_fit_s=sum(s for _, s in first),
        qe=qe,
        nodes=len(nodes),
        load=load,
    )
    (args.out / f"{stem}.json").write_text(json.dumps(record, indent=1))
    (args.out / f"{stem}.md").write_text(markdown + "\n")


if __name__ == "__main__":
    main()
