"""Why standard GNG's QE is close to ours: QE against samples seen, per epoch and per phase.

python -m experiments.studies.qe_diagnosis --out results/qe_diagnosis
python -m experiments.studies.qe_diagnosis --smoke   (seconds, a generated room)

For a few 7-Scenes frames (voxelised at 0.01), one seed each:
- standard GNG (Fritzke's parameters), learned in slices of ``--slice`` samples: the sample at
  which it first holds ``max_nodes`` nodes, its QE then, and its QE at the end of that epoch
  (the paper's stopping rule, "the number of nodes at the end of the epoch reaches 2000"), with
  the samples it learned at full size in between; also runs with other parameters inside the
  usual ranges (``--variants``);
- Fast MS-DBL-GNG (``jaxgng.fit``'s own jitted phases, same keys, so the same map as ``fit``):
  nodes and QE after every phase, the points each phase learned, and one more epoch than its
  stopping rule runs (fine-tuning at full size, as standard GNG gets).
Prints markdown tables and writes JSON.
"""

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxgng
from experiments._shared import ROOT
from experiments._shared.results import markdown_table, save_records, write_text_atomic
from jaxgng._compile.buckets import bucket_length
from jaxgng.baselines import StandardGNGConfig, voxel_downsample
from jaxgng.baselines import standard as std
from jaxgng.gng.batches import phase_span
from jaxgng.gng.fitting import _epoch_inputs, _phase_jit, _start_jit, pad_clouds

FRAMES = ("frame-000000", "frame-000450", "frame-000950")


def node_qe(cloud, weights, active):
    return jaxgng.quantization_error(cloud, np.asarray(weights)[np.asarray(active)])


def trace_standard(cloud, seed, cfg, slice_samples):
    """Standard GNG as ``standard_gng`` runs it (same keys, same order), measured in slices."""
    key = jax.random.key(seed)
    start_key, order_key = jax.random.split(key)
    points = jnp.asarray(cloud)
    carry = std._start(points, start_key, cfg)
    block = cfg.insert_every
    per_slice = max(1, slice_samples // block) * block
    seen, first_full, epochs = 0, None, []
    for epoch in range(1, cfg.max_epochs + 1):
        order = jax.random.permutation(jax.random.fold_in(order_key, epoch), len(cloud))
        order = order[: len(cloud) // block * block].astype(jnp.int32)
        # Slices only while the count can first reach M in them; otherwise a whole epoch.
        pieces = (
            [order]
            if first_full is not None
            else np.split(np.asarray(order), np.arange(per_slice, len(order), per_slice))
        )
        for piece in pieces:
            carry = std._epoch(carry, points, jnp.asarray(piece), cfg)
            seen += len(piece)
            if first_full is None and int(jnp.sum(carry.active)) >= cfg.max_nodes:
                first_full = dict(
                    epoch=epoch,
                    samples=seen,
                    qe=node_qe(cloud, carry.weights, carry.active),
                )
        nodes = int(jnp.sum(carry.active))
        epochs.append(
            dict(
                epoch=epoch,
                samples=seen,
                nodes=nodes,
                qe=node_qe(cloud, carry.weights, carry.active),
            )
        )
        if nodes >= cfg.max_nodes:
            break
    return dict(
        first_full=first_full,
        epochs=epochs,
        end=epochs[-1],
        samples_at_full_size=seen - first_full["samples"] if first_full else 0,
    )


def trace_ours(cloud, seed, cfg, extra_epochs):
    """``jaxgng.fit`` unrolled (its jitted units, same keys): QE after every phase."""
    key = jax.random.key(seed)
    padded, mask = pad_clouds([cloud], length=bucket_length(len(cloud)))
    points, valid = jnp.asarray(padded[0]), jnp.asarray(mask[0])
    points, valid, state, regions, per_region = _start_jit(points, valid, key, cfg=cfg)
    phases, stop_epoch, seen = [], None, 0
    for epoch in range(1, cfg.max_epochs + 1 + extra_epochs):
        rows, prune = _epoch_inputs(regions, per_region, key, epoch, cfg)
        for phase in range(1, cfg.n_phases + 1):
            n = int(phase_span(phase, per_region, cfg)[1]) * cfg.learnings_per_phase
            state = _phase_jit(state, points, rows, per_region, prune, epoch, phase, cfg=cfg)
            seen += n
            phases.append(
                dict(
                    epoch=epoch,
                    phase=phase,
                    points_learned=n,
                    samples=seen,
                    nodes=int(state.n_active()),
                    qe=node_qe(cloud, state.weights, state.active),
                    after_stop=stop_epoch is not None,
                )
            )
        if stop_epoch is None and int(state.n_active()) >= cfg.max_nodes:
            stop_epoch = epoch
        if stop_epoch is not None and epoch >= stop_epoch + extra_epochs:
            break
    return dict(phases=phases, stop_epoch=stop_epoch)


def main():
    parser = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "qe_diagnosis")
    parser.add_argument("--frames", nargs="+", default=list(FRAMES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--slice", type=int, default=1000, help="samples per measured slice")
    parser.add_argument(
        "--variants", action="store_true", help="also standard GNG with eps_b 0.05, a_max 100"
    )
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.smoke:
        from jaxgng.scenes.synthetic import room_cloud

        clouds = {"room": room_cloud(4000, seed=0)}
        std_cfg = StandardGNGConfig(max_nodes=100)
        fit_cfg = jaxgng.GNGConfig(max_nodes=100, n_starts=10, n_phases=4)
        args.slice = 500
    else:
        from jaxgng._util.data import require_data_dir
        from jaxgng.io import read_cloud

        root = require_data_dir() / "clouds" / "7scenes_redkitchen"
        clouds = {f: voxel_downsample(read_cloud(root / f"{f}.ply"), 0.01) for f in args.frames}
        std_cfg, fit_cfg = StandardGNGConfig(), jaxgng.GNGConfig()
    variants = {"Fritzke (eps_b 0.2, eps_n 0.006, a_max 50)": std_cfg}
    if args.variants:
        variants["eps_b 0.05"] = dataclasses.replace(std_cfg, eps_winner=0.05)
        variants["a_max 100"] = dataclasses.replace(std_cfg, max_age=100)
    records = []
    for name, cloud in clouds.items():
        for label, cfg in variants.items():
            start = time.perf_counter()
            trace = trace_standard(cloud, args.seed, cfg, args.slice)
            records.append(
                dict(
                    cloud=name,
                    method="Standard GNG",
                    variant=label,
                    **trace,
                    seconds=time.perf_counter() - start,
                )
            )
            print(name, label, trace["first_full"], trace["end"], flush=True)
        trace = trace_ours(cloud, args.seed, fit_cfg, extra_epochs=1)
        records.append(dict(cloud=name, method="Fast MS-DBL-GNG 2", **trace))
        save_records(args.out / "qe_diagnosis.json", vars_settings(args), records)
    md = markdown(records)
    print(md)
    write_text_atomic(args.out / "qe_diagnosis.md", md)


def vars_settings(args):
    return dict(frames=list(args.frames), seed=args.seed, slice=args.slice, smoke=args.smoke)


def markdown(records):
    rows = []
    for r in records:
        if r["method"] != "Standard GNG":
            continue
        f, e = r["first_full"] or {}, r["end"]
        rows.append(
            [
                r["cloud"],
                r["variant"],
                f.get("samples", "-"),
                f"{f['qe']:.5f}" if f else "-",
                e["samples"],
                f"{e['qe']:.5f}",
                r["samples_at_full_size"],
            ]
        )
    head = [
        "cloud",
        "standard GNG",
        "samples at first M nodes",
        "QE then (m)",
        "samples at end of epoch",
        "QE at end (m)",
        "samples at full size",
    ]
    out = ["## Standard GNG: first reaching M nodes vs the end of that epoch", ""]
    out += [markdown_table(head, rows), ""]
    rows = []
    for r in records:
        if r["method"] == "Standard GNG":
            continue
        for p in r["phases"]:
            rows.append(
                [
                    r["cloud"],
                    p["epoch"],
                    p["phase"],
                    p["points_learned"],
                    p["samples"],
                    p["nodes"],
                    f"{p['qe']:.5f}",
                    "yes" if p["after_stop"] else "",
                ]
            )
    head = ["cloud", "epoch", "phase", "points learned", "total", "nodes", "QE (m)", "extra epoch"]
    out += ["## Fast MS-DBL-GNG (twice): after every phase", "", markdown_table(head, rows), ""]
    return "\n".join(out)


if __name__ == "__main__":
    main()
