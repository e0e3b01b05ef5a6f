"""Several RANSAC hypotheses per camera pair: how often is the right pose among them?

    python -m experiments.studies.pair_hypotheses --seeds 1 --out results/pair_hypotheses
    python -m experiments.studies.pair_hypotheses --smoke --out /tmp/ph   # synthetic, 3 cameras

For Table 7's sets (the 7-Scenes 5-view set, the 5 slambook views; ``--smoke``: the synthetic
demo room), every camera's 2000-node map (``build_map``'s fits, in the camera's own frame) is
registered to every other one, both directions, with ``register`` and with
``register_hypotheses(k)``, at ``pair_seed(seed, [i], [j])`` as ``build_map`` would. Each
hypothesis is scored against the ground truth ``inv(P_j) @ P_i``; "right" is within 5 deg /
10 cm. The table counts, per set, the pairs whose best hypothesis is right, those where only a
lower-ranked one is (what a cycle-consistency choice could recover), and those with none right
(no overlap, or a failure no hypothesis fixes), with the hypotheses per pair and the median wall
time of each call. Writes pair_hypotheses.md and pair_hypotheses.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from experiments._shared.poses import pose_errors
from experiments._shared.results import markdown_table, write_text_atomic
from experiments.paper.table7_multicamera import SET_7SCENES, SET_SLAMBOOK, load_sets
from jaxgng.calibration import build_map, pair_seed
from jaxgng.registration import register, register_hypotheses

RIGHT_DEG, RIGHT_M = 5.0, 0.10


def run_set(data_set, seed, k) -> list[dict]:
    """One record per ordered camera pair of ``data_set``."""
    clouds, truths = data_set["clouds"], data_set["poses"]
    maps = build_map(clouds, seed=seed, max_rounds=0).maps  # the fits alone
    records = []
    for i in range(len(clouds)):
        for j in range(len(clouds)):
            if i == j:
                continue
            source, target = maps[i][0], maps[j][0]
            truth = np.linalg.inv(truths[j]) @ truths[i]
            pair = pair_seed(seed, [i], [j])
            tick = time.perf_counter()
            single = register(source, target, seed=pair)
            single_seconds = time.perf_counter() - tick
            tick = time.perf_counter()
            hypotheses = register_hypotheses(source, target, k, seed=pair)
            many_seconds = time.perf_counter() - tick
            rows = []
            for h in hypotheses:
                angle, shift = pose_errors(h.transform, truth)
                rows.append(
                    dict(
                        rank=h.hypothesis,
                        rotation_deg=angle,
                        translation_m=shift,
                        right=bool(angle < RIGHT_DEG and shift < RIGHT_M),
                        fitness=h.fitness,
                        support=h.support,
                        success=h.success,
                        global_inliers=h.global_inliers,
                    )
                )
            assert np.array_equal(hypotheses[0].transform, single.transform)
            records.append(
                dict(
                    set=data_set["name"],
                    seed=seed,
                    source=i,
                    target=j,
                    register_seconds=single_seconds,
                    hypotheses_seconds=many_seconds,
                    hypotheses=rows,
                )
            )
            ranks = [(r["rank"], round(r["rotation_deg"], 1), r["success"]) for r in rows]
            print(f"{data_set['name']} s{seed} {i}->{j}: {ranks}", flush=True)
    return records


def summarise(records, k) -> str:
    header = [
        "set",
        "pairs",
        "best right",
        "only a lower rank right",
        "none right",
        "hypotheses / pair",
        "wrong best with success",
        "register (s)",
        f"register_hypotheses k={k} (s)",
    ]
    rows = []
    for name in dict.fromkeys(r["set"] for r in records):
        group = [r for r in records if r["set"] == name]
        best = sum(r["hypotheses"][0]["right"] for r in group)
        lower = sum(
            (not r["hypotheses"][0]["right"]) and any(h["right"] for h in r["hypotheses"])
            for r in group
        )
        wrong_success = sum(
            (not r["hypotheses"][0]["right"]) and r["hypotheses"][0]["success"] for r in group
        )
        rows.append(
            [
                name,
                len(group),
                best,
                lower,
                len(group) - best - lower,
                f"{statistics.mean(len(r['hypotheses']) for r in group):.2f}",
                wrong_success,
                f"{statistics.median(r['register_seconds'] for r in group):.2f}",
                f"{statistics.median(r['hypotheses_seconds'] for r in group):.2f}",
            ]
        )
    return markdown_table(header, rows)


def main() -> None:
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--k", type=int, default=5, help="hypotheses per pair")
    parser.add_argument("--sets", default=f"{SET_7SCENES},{SET_SLAMBOOK}")
    parser.add_argument("--smoke", action="store_true", help="the synthetic room, seconds")
    parser.add_argument("--out", default="results/pair_hypotheses")
    args = parser.parse_args()
    args.sets = args.sets.split(",")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    records = []
    for data_set in load_sets(args):
        for seed in range(args.seeds):
            records.extend(run_set(data_set, seed, args.k))
    table = summarise(records, args.k)
    note = (
        f"right: within {RIGHT_DEG:g} deg / {100 * RIGHT_M:g} cm of the ground truth; "
        f"{args.seeds} seed(s), k={args.k}; load average at the start {load:.1f} "
        f"({os.cpu_count()} cores)"
    )
    print("\n" + table + "\n\n" + note)
    write_text_atomic(out / "pair_hypotheses.md", table + "\n\n" + note + "\n")
    settings = dict(seeds=args.seeds, k=args.k, sets=args.sets, smoke=args.smoke)
    write_text_atomic(
        out / "pair_hypotheses.json",
        json.dumps(dict(settings=settings, load=load, records=records), indent=1),
    )


if __name__ == "__main__":
    main()
