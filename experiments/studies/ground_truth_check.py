"""How good is the ground truth? Pairwise dense optima of the Table 7 sets, started at the truth.

    python -m experiments.studies.ground_truth_check --out results/ground_truth_check
    python -m experiments.studies.ground_truth_check --smoke --out /tmp/gt  # synthetic, exact truth

For every ordered pair of views whose 0.02 m clouds overlap by at least ``--min-overlap`` at the
ground truth, Colored ICP (Open3D, at 0.04 then 0.02 m, up to 100 iterations each) runs from the
ground-truth relative pose to its optimum. Reported per pair: the overlap (fraction of source
points within 2 cm of the target) and RMSE at the truth and at the optimum, and how far the
optimum sits from the truth. Then every triangle of views whose three pairs have an optimum: the
rotation and translation of the loop a -> b -> c -> a composed from the optima (identity if the
optima agree with each other). A pair whose ICP lost more than 0.01 of its overlap slid off and
has no optimum: it is listed, and left out of the summary and the loops. When the optima close
their loops much better than they agree with the truth, the clouds are consistent among
themselves and the ground truth is not their best alignment: errors against it below that level
cannot be shown by this data.
Writes ground_truth_check.md and .json.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from experiments._shared.poses import pose_errors
from experiments.paper.table7_multicamera import SET_7SCENES, SET_SLAMBOOK, load_sets
from jaxgng._util.geometry import voxel
from jaxgng.registration import evaluate, refine_colored_icp


def check(data_set, min_overlap):
    fine = [voxel(voxel(c, 0.01), 0.02) for c in data_set["clouds"]]
    truths, views = data_set["poses"], data_set["views"]

    def truth(a, b):  # a -> b
        return np.linalg.inv(truths[b]) @ truths[a]

    pairs, optima = [], {}
    for a, b in itertools.permutations(range(len(fine)), 2):
        before, rmse_before, _ = evaluate(fine[a], fine[b], truth(a, b), 0.02)
        if before < min_overlap:
            continue
        result = refine_colored_icp(
            fine[a], fine[b], truth(a, b), distance=0.02, scales=(2.0, 1.0), max_iterations=100
        )
        after, rmse_after, _ = evaluate(fine[a], fine[b], result.transform, 0.02)
        angle, shift = pose_errors(result.transform, truth(a, b))
        # an ICP that lost overlap slid off (planar or uniformly coloured views): no optimum
        converged = after >= before - 0.01
        if converged:
            optima[a, b] = result.transform
        pairs.append(
            {
                "source": views[a],
                "target": views[b],
                "overlap_truth": before,
                "rmse_truth_m": rmse_before,
                "overlap_optimum": after,
                "rmse_optimum_m": rmse_after,
                "optimum_from_truth_deg": angle,
                "optimum_from_truth_m": shift,
                "converged": bool(converged),
            }
        )
    loops = []
    for a, b, c in itertools.combinations(range(len(fine)), 3):
        if all(key in optima for key in ((a, b), (b, c), (c, a))):
            loop = optima[c, a] @ optima[b, c] @ optima[a, b]
            angle, shift = pose_errors(loop, np.eye(4))
            loops.append({"views": [views[a], views[b], views[c]], "deg": angle, "m": shift})
    return {"set": data_set["name"], "pairs": pairs, "loops": loops}


def markdown(results):
    lines = []
    for result in results:
        pairs, loops = result["pairs"], result["loops"]
        lines += [
            f"### {result['set']}",
            "",
            "| pair | overlap at the truth | at the optimum | RMSE truth / optimum (mm) | "
            "optimum from the truth |",
            "|---|---|---|---|---|",
        ]
        for p in pairs:
            lines.append(
                f"| {p['source']} -> {p['target']} | {p['overlap_truth']:.3f} | "
                f"{p['overlap_optimum']:.3f} | {1000 * p['rmse_truth_m']:.1f} / "
                f"{1000 * p['rmse_optimum_m']:.1f} | {p['optimum_from_truth_deg']:.2f}° / "
                f"{100 * p['optimum_from_truth_m']:.1f} cm |"
            )
        good = [p for p in pairs if p["converged"]]
        moved = np.array([[p["optimum_from_truth_deg"], p["optimum_from_truth_m"]] for p in good])
        lines.append("")
        if len(moved):
            lines.append(
                f"Optimum from the truth, median over the {len(good)} of {len(pairs)} pairs "
                f"whose ICP kept its overlap (within 0.01): {np.median(moved[:, 0]):.2f}° / "
                f"{100 * np.median(moved[:, 1]):.1f} cm; overlap higher at the optimum in "
                f"{sum(p['overlap_optimum'] > p['overlap_truth'] for p in good)} of {len(good)}."
            )
        if loops:
            closure = np.array([[loop["deg"], loop["m"]] for loop in loops])
            lines.append(
                f"Loops of the optima ({len(loops)}): median {np.median(closure[:, 0]):.2f}° / "
                f"{100 * np.median(closure[:, 1]):.1f} cm, largest {closure[:, 0].max():.2f}° / "
                f"{100 * closure[:, 1].max():.1f} cm."
            )
        lines.append("")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("results/ground_truth_check"))
    parser.add_argument(
        "--sets",
        nargs="+",
        default=[SET_7SCENES, SET_SLAMBOOK],
        choices=[SET_7SCENES, SET_SLAMBOOK],
    )
    parser.add_argument("--min-overlap", type=float, default=0.15)
    parser.add_argument(
        "--smoke", action="store_true", help="the synthetic room rendered without noise"
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.smoke:  # exact depth: the truth is the optimum, which the check must find
        from jaxgng.scenes.synthetic import demo_scene

        scene = demo_scene(n_cameras=3, seed=0, noise=None)
        sets = [
            {
                "name": "synthetic",
                "views": ["0", "1", "2"],
                "clouds": scene["clouds"],
                "poses": scene["poses"],
            }
        ]
    else:
        sets = load_sets(SimpleNamespace(smoke=False, sets=args.sets))
    results = [check(data_set, args.min_overlap) for data_set in sets]
    text = markdown(results)
    command = "python -m experiments.studies.ground_truth_check"
    command += " --smoke" if args.smoke else ""
    (args.out / "ground_truth_check.md").write_text(f"{command}\n\n{text}")
    (args.out / "ground_truth_check.json").write_text(json.dumps(results, indent=1))
    print(text)
    print(f"wrote {args.out}/ground_truth_check.md and .json")


if __name__ == "__main__":
    main()
