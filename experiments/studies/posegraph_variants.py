"""Which constraints the pose graph should use: variants compared on the same registrations.

    python -m experiments.studies.posegraph_variants --out results/posegraph_variants  # ~8 min idle
    python -m experiments.studies.posegraph_variants --sets synthetic --synthetic-seeds 1   # ~1 min
    python -m experiments.studies.posegraph_variants --smoke --out /tmp/pgv  # 3 small maps

For each set and seed this fits the maps once and runs the paper's greedy merging once
(``jaxgng.calibration.greedy.GreedyMerger``, the object ``build_map`` uses), then optimises a pose
graph over several choices of constraints, all from the same greedy start:

- ``greedy``: no pose graph (the paper's strategy).
- ``pose graph (library)``: ``refine="posegraph"``'s constraints, ``pose_graph_edges``: the merges
  trusted, every other accepted single-camera registration in both directions.
- ``+ dense re-refinement``: the same constraints, each first fine-tuned by Colored ICP on the two
  cameras' 0.02 m clouds (session 2's design).
- ``merged pairs kept as well``: also the raw registrations of the camera pairs a merge joined.
- ``no trusted merges``: only the registrations, both directions, all prunable.
- ``one per pair``: the merges, and for other pairs only the direction of higher score.

Sets: the Table 7 protocol (``experiments.paper.table7_multicamera``: each view under its own
random rigid transform, order shuffled, reference ``"largest"``) on 7-Scenes and slambook, and
the clean synthetic rooms ``demo_scene(n_cameras=4, seed=s)`` (views in their own frames,
reference camera 0, exact truth). Reported: the median and largest camera-centre error of the
non-reference cameras, and the median rotation error. Writes variants.md and variants.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from experiments.paper import table7_multicamera as table7

SETS = (table7.SET_7SCENES, table7.SET_SLAMBOOK, table7.SET_SYNTHETIC)


def trials(name: str, seeds: int, cameras: int = 4):
    """Yield (seed, inputs, trial, reference): the inputs in shuffled order, and ``trial`` the
    ``order``, ``moves``, ``truths`` and ``clouds`` (per original view) that
    ``table7_multicamera.score`` takes. The synthetic rooms are neither moved nor shuffled.
    """
    if name == table7.SET_SYNTHETIC:
        from jaxgng.scenes.synthetic import demo_scene

        for seed in range(seeds):
            scene = demo_scene(n_cameras=cameras, seed=seed)
            clouds = scene["clouds"]
            trial = dict(
                order=list(range(len(clouds))),
                moves=[np.eye(4) for _ in clouds],
                truths=scene["poses"],
                clouds=clouds,
            )
            yield seed, clouds, trial, 0
        return
    args = argparse.Namespace(smoke=False, sets=[name])
    data_set = table7.load_sets(args)[0]
    clouds, truths = data_set["clouds"], data_set["poses"]
    n = len(clouds)
    for seed in range(seeds):
        rng = np.random.default_rng([seed, n])  # the draw of table7_multicamera.run
        moves = [table7.random_rigid(rng) for _ in range(n)]
        order = [int(i) for i in rng.permutation(n)]
        inputs = [table7.moved(clouds[i], moves[i]) for i in order]
        trial = dict(order=order, moves=moves, truths=truths, clouds=clouds)
        yield seed, inputs, trial, "largest"


def variant_edges(merger, fine):
    """Constraint lists ``(source, target, T, trusted, source_points, target_points)``."""
    from jaxgng._util.geometry import spacing as _spacing
    from jaxgng.registration import evaluate

    nodes = merger.camera_maps
    library = merger.pose_graph_edges()
    registrations = {}
    for (source_key, target_key), (accepted, score, transform, _) in merger.cache.items():
        if accepted and len(source_key) == 1 and len(target_key) == 1:
            (s,), (t,) = tuple(source_key), tuple(target_key)
            registrations[(s, t)] = (score, transform)
    both = [(s, t, T, False, nodes[s], nodes[t]) for (s, t), (_, T) in registrations.items()]
    trusted = [(s, t, T, True, nodes[s], nodes[t]) for s, t, T in merger.trusted]
    merged = {frozenset((s, t)) for s, t, _ in merger.trusted}
    best = {}
    for (s, t), (score, T) in registrations.items():
        pair = frozenset((s, t))
        if pair not in merged and (pair not in best or score > best[pair][0]):
            best[pair] = (score, s, t, T)
    one = [(s, t, T, False, nodes[s], nodes[t]) for _, s, t, T in best.values()]

    def dense(edges):
        refine = merger.refine_fn
        out = []
        for s, t, T, is_trusted, _, _ in edges:
            a, b = fine[s], fine[t]
            distance = 1.5 * max(_spacing(a[:, :3]), _spacing(b[:, :3]))
            before = evaluate(a, b, T, distance)[0]
            candidate = np.asarray(refine(a, b, T).transform, np.float64)
            if np.all(np.isfinite(candidate)) and evaluate(a, b, candidate, distance)[0] >= before:
                T = candidate
            out.append((s, t, T, is_trusted, a, b))
        return out

    return {
        "pose graph (library)": library,
        "+ dense re-refinement": dense(library),
        "merged pairs kept as well": both + trusted,
        "no trusted merges": both,
        "one per pair": one + trusted,
    }


def run(args):
    import jaxgng.calibration.build as multiview
    import jaxgng.calibration.greedy as merging
    from jaxgng._util.geometry import voxel
    from jaxgng.calibration.pairs import DefaultRegister, default_refine
    from jaxgng.calibration.posegraph import optimise_pose_graph

    rows = []
    for name in args.sets:
        for seed, clouds, trial, reference in trials(name, args.seeds, args.cameras):
            fit = multiview.build_map(
                clouds, seed=seed, config=args.config, icp=False, max_rounds=0, refine="greedy"
            )
            nodes = [m for m, _ in fit.maps]
            merger = merging.GreedyMerger(
                nodes,
                DefaultRegister("ransac"),
                default_refine(),
                seed,
                None,
                0.0,
                workers=1,
            )
            merger.run(len(clouds) - 1)
            ref = merger.reference_camera(reference)
            greedy = merger.poses_to(ref)
            fine = [voxel(voxel(c, 0.01), 0.02) for c in clouds]
            results = {"greedy": greedy}
            for label, edges in variant_edges(merger, fine).items():
                results[label] = optimise_pose_graph(greedy, edges, reference=ref)
            for label, poses in results.items():
                # scored between the views' own frames, as Table 7 does
                cameras = table7.score(poses, seconds=0.0, reference=ref, **trial)["cameras"]
                errors = [
                    (c["rotation_deg"], c["translation_m"]) for c in cameras if c["connected"]
                ]
                rows.append(
                    {
                        "set": name,
                        "seed": seed,
                        "variant": label,
                        "rotation_deg": [float(a) for a, _ in errors],
                        "translation_m": [float(t) for _, t in errors],
                    }
                )
                shown = " ".join(f"{a:.2f}/{100 * t:.1f}" for a, t in errors)
                print(f"{name} seed {seed} | {label}: (deg/cm) {shown}", flush=True)
    return rows


def summarise(rows):
    table = []
    for name in dict.fromkeys(row["set"] for row in rows):
        for label in dict.fromkeys(row["variant"] for row in rows if row["set"] == name):
            group = [row for row in rows if row["set"] == name and row["variant"] == label]
            tra = np.concatenate([row["translation_m"] for row in group])
            rot = np.concatenate([row["rotation_deg"] for row in group])
            table.append(
                {
                    "set": name,
                    "variant": label,
                    "cameras": int(len(tra)),
                    "median_translation_cm": float(100 * np.median(tra)),
                    "max_translation_cm": float(100 * tra.max()),
                    "median_rotation_deg": float(np.median(rot)),
                }
            )
    return table


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("results/posegraph_variants"))
    parser.add_argument("--seeds", type=int, default=5, help="seeds per real set")
    parser.add_argument("--synthetic-seeds", type=int, default=3, help="synthetic rooms")
    parser.add_argument("--sets", nargs="+", default=list(SETS), choices=SETS)
    parser.add_argument(
        "--smoke", action="store_true", help="one synthetic room, 3 cameras, 400-node maps"
    )
    args = parser.parse_args(argv)
    import jaxgng

    config, cameras = jaxgng.GNGConfig(), 4
    if args.smoke:
        args.sets, args.synthetic_seeds, cameras = [table7.SET_SYNTHETIC], 1, 3
        config = jaxgng.GNGConfig(max_nodes=400, n_starts=20, n_phases=5)
    if args.seeds < 1 or args.synthetic_seeds < 1:
        parser.error("--seeds and --synthetic-seeds must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.sets:
        seeds = args.synthetic_seeds if name == table7.SET_SYNTHETIC else args.seeds
        rows += run(argparse.Namespace(sets=[name], seeds=seeds, config=config, cameras=cameras))
    table = summarise(rows)
    lines = [
        "| set | variant | cameras | median trans (cm) | max trans (cm) | median rot (°) |",
        "|---|---|---|---|---|---|",
    ]
    for row in table:
        lines.append(
            f"| {row['set']} | {row['variant']} | {row['cameras']} | "
            f"{row['median_translation_cm']:.2f} | {row['max_translation_cm']:.1f} | "
            f"{row['median_rotation_deg']:.2f} |"
        )
    text = "\n".join(lines)
    command = "python -m experiments.studies.posegraph_variants " + " ".join(argv or sys.argv[1:])
    (args.out / "variants.md").write_text(f"{command.strip()}\n\n{text}\n")
    (args.out / "variants.json").write_text(
        json.dumps({"command": command.strip(), "table": table, "rows": rows}, indent=1)
    )
    print(text)
    print(f"wrote {args.out}/variants.md, variants.json")


if __name__ == "__main__":
    main()
