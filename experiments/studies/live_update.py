"""Maps that keep learning: one map carried along a stream of 7-Scenes frames vs fresh fits.

python -m experiments.studies.live_update --out results/live_update [--frames 101] [--every 1]
                                                             (--smoke: generated frames, seconds)

The staged RedKitchen frames (every 10th of the sequence: 0, 10, ..., 990, 999) are put in the
world frame with their ground-truth poses and averaged at 1 cm, as a camera stream a mapper
would see. For each frame, in order:

* fresh: ``jaxgng.fit(frame, seed)`` from scratch;
* carried: the map carried along the stream, ``fit(frame, seed, init=carried)`` (frame 0 is
  the fresh map);
* pair: the fresh map of the previous frame continued on this frame, the issue's "a map fitted
  on one frame and continued on a frame 10 frames later".

Every fit is timed after its programs were compiled (the size buckets of all frames are warmed
first; the compilations during the timed fits are counted and reported). The QE of every map is
measured on its frame. Prints a table, writes JSON (after every frame, so a cut run keeps what
it did) and a PNG of QE and seconds per frame.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from experiments._shared.results import markdown_table, write_text_atomic

QE_PAIR_TARGET = 1.02  # pair QE <= 1.02 x fresh
TIME_PAIR_TARGET = 0.4  # pair time <= 0.4 x fresh
QE_STREAM_TARGET = 1.05  # carried QE within 5 % of fresh at every frame


def world_frames(every: int, count: int, voxel: float):
    """(name, f32[D, 6]) of every ``every``-th staged frame, in the world frame, voxelised."""
    from jaxgng._util.data import require_data_dir
    from jaxgng.baselines.downsample import voxel_downsample
    from jaxgng.io import Intrinsics, read_pose, read_rgbd_frame

    root = require_data_dir() / "7scenes_redkitchen"
    intrinsics = Intrinsics.from_file(root / "camera-intrinsics.txt")
    stems = sorted(p.name[: -len(".pose.txt")] for p in (root / "frames").glob("*.pose.txt"))
    for stem in stems[::every][:count]:
        base = root / "frames" / stem
        cloud = read_rgbd_frame(f"{base}.color.jpg", f"{base}.depth.png", intrinsics)
        pose = read_pose(f"{base}.pose.txt").astype(np.float32)
        cloud[:, :3] = cloud[:, :3] @ pose[:3, :3].T + pose[:3, 3]
        yield stem, voxel_downsample(cloud, voxel)


def smoke_frames(count: int):
    """A generated room seen by a camera sliding along it: small frames for the smoke test."""
    from jaxgng.scenes.synthetic import room_cloud

    room = room_cloud(40_000, seed=0)
    for k in range(count):
        centre = -1.0 + 0.15 * k
        keep = np.abs(room[:, 0] - centre) < 1.5
        yield f"smoke-{k}", room[keep]


COMPILED = [0]  # compilations during the timed fits


def timed(cloud, config, seed, init=None):
    """A fit, its wall and CPU seconds; compilations during it are added to ``COMPILED``."""
    import jax

    import jaxgng

    with jaxgng.count_compilations() as compiled:
        start, cpu = time.perf_counter(), time.process_time()
        state = jaxgng.fit(cloud, seed=seed, config=config, init=init)
        jax.block_until_ready(state.weights)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    COMPILED[0] += compiled.count
    return state, seconds, cpu


def run(args) -> dict:
    import jaxgng

    if args.smoke:
        config = jaxgng.GNGConfig(max_nodes=256, n_starts=8, n_phases=4)
        frames = list(smoke_frames(args.frames))
    else:
        config = jaxgng.GNGConfig()
        frames = list(world_frames(args.every, args.frames, args.voxel))
    # Warm every size bucket (and the continued phases) so that timings exclude compilation.
    warmed = {}
    for _, cloud in frames:
        bucket = jaxgng.bucket_length(len(cloud))
        if bucket not in warmed:
            warmed[bucket] = jaxgng.fit(cloud, seed=args.seed, config=config)
            jaxgng.fit(cloud, seed=args.seed, config=config, init=warmed[bucket])
    settings = dict(
        frames=len(frames), every=args.every, voxel=args.voxel, seed=args.seed, smoke=args.smoke
    )
    records, carried, previous = [], None, None
    load_start = os.getloadavg()
    for name, cloud in frames:
        fresh, fresh_s, fresh_cpu = timed(cloud, config, args.seed)
        record = dict(frame=name, points=len(cloud), fresh_s=fresh_s, fresh_cpu_s=fresh_cpu)
        record["fresh_qe"] = jaxgng.quantization_error(cloud, jaxgng.export_graph(fresh)[0])
        if carried is None:
            carried = fresh
            record.update(carried_s=fresh_s, carried_cpu_s=fresh_cpu)
        else:
            carried, seconds, cpu = timed(cloud, config, args.seed, carried)
            pair, pair_s, pair_cpu = timed(cloud, config, args.seed, previous)
            pair_qe = jaxgng.quantization_error(cloud, jaxgng.export_graph(pair)[0])
            record.update(carried_s=seconds, carried_cpu_s=cpu, pair_s=pair_s)
            record.update(pair_cpu_s=pair_cpu, pair_qe=pair_qe)
        record["carried_qe"] = jaxgng.quantization_error(cloud, jaxgng.export_graph(carried)[0])
        record["carried_nodes"] = int(carried.n_active())
        records.append(record)
        previous = fresh
        print(row(record)[0] + " | " + " | ".join(row(record)[1:]), flush=True)
        result = dict(settings=settings, records=records, load_start=load_start)
        result.update(load_now=os.getloadavg(), compilations=COMPILED[0])
        save(args.out, result)
    return result


def row(r: dict) -> list[str]:
    pair = r.get("pair_qe")
    return [
        r["frame"],
        f"{r['points']:,}",
        f"{100 * r['fresh_qe']:.3f}",
        f"{100 * r['carried_qe']:.3f}",
        f"{r['carried_qe'] / r['fresh_qe']:.3f}",
        "" if pair is None else f"{100 * pair:.3f}",
        "" if pair is None else f"{pair / r['fresh_qe']:.3f}",
        f"{r['fresh_s']:.2f}",
        f"{r['carried_s']:.2f}",
        "" if pair is None else f"{r['pair_s'] / r['fresh_s']:.2f}",
        "" if pair is None else f"{r['pair_cpu_s'] / r['fresh_cpu_s']:.2f}",
    ]


HEADER = [
    "frame", "points", "QE fresh (cm)", "QE carried (cm)", "carried / fresh", "QE pair (cm)",
    "pair / fresh", "s fresh", "s carried", "pair s / fresh s", "pair CPU s / fresh CPU s",
]  # fmt: skip


def summary(result: dict) -> str:
    records = result["records"]
    later = [r for r in records if "pair_qe" in r]
    lines = [markdown_table(HEADER, [row(r) for r in records]), ""]
    if later:
        pair_qe = np.array([r["pair_qe"] / r["fresh_qe"] for r in later])
        pair_s = np.array([r["pair_s"] / r["fresh_s"] for r in later])
        pair_cpu = np.array([r["pair_cpu_s"] / r["fresh_cpu_s"] for r in later])
        carried = np.array([r["carried_qe"] / r["fresh_qe"] for r in later])
        lines += [
            f"- pair (fresh map of frame k continued on frame k+1), {len(later)} pairs: QE / "
            f"fresh median {np.median(pair_qe):.3f}, max {pair_qe.max():.3f} (target "
            f"<= {QE_PAIR_TARGET}; met on {(pair_qe <= QE_PAIR_TARGET).sum()} of {len(later)}); "
            f"time / fresh median {np.median(pair_s):.2f} wall, {np.median(pair_cpu):.2f} CPU "
            f"(target <= {TIME_PAIR_TARGET}).",
            f"- carried along {len(records)} frames: QE / fresh median {np.median(carried):.3f}, "
            f"max {carried.max():.3f} (target <= {QE_STREAM_TARGET} at every frame: "
            f"{'met' if carried.max() <= QE_STREAM_TARGET else 'missed'}).",
        ]
    lines.append(
        f"- load average at start {result['load_start'][0]:.1f}, at end "
        f"{result['load_now'][0]:.1f}; compilations during the timed fits: "
        f"{result['compilations']}."
    )
    return "\n".join(lines)


def save(out: Path, result: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "live_update.json", json.dumps(result, indent=1))


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = result["records"]
    x = np.arange(len(records))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    top.plot(x, [100 * r["fresh_qe"] for r in records], label="fresh fit")
    top.plot(x, [100 * r["carried_qe"] for r in records], label="carried along")
    pairs = [(i, 100 * r["pair_qe"]) for i, r in enumerate(records) if "pair_qe" in r]
    if pairs:
        top.plot(*zip(*pairs), ":", label="previous frame's fresh map, continued")
    top.set_ylabel("QE (cm)")
    top.legend()
    bottom.plot(x, [r["fresh_s"] for r in records], label="fresh fit")
    bottom.plot(x, [r["carried_s"] for r in records], label="carried along")
    bottom.set_ylabel("seconds per frame (wall)")
    bottom.set_xlabel(f"frame (every {10 * result['settings']['every']}th of the sequence)")
    bottom.legend()
    top.set_title("Fast MS-DBL-GNG maps that keep learning (7-Scenes RedKitchen)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(
        prog=f"python -m {__spec__.name}", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results/live_update"))
    parser.add_argument("--frames", type=int, default=101, help="how many frames to stream")
    parser.add_argument("--every", type=int, default=1, help="take every k-th staged frame")
    parser.add_argument("--voxel", type=float, default=0.01, help="voxel size in metres")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="generated frames, seconds")
    parser.add_argument(
        "--from-json", action="store_true", help="only redo the table and PNG of --out's JSON"
    )
    args = parser.parse_args()
    if args.frames < 1 or args.every < 1:
        parser.error("--frames and --every must be >= 1")
    if args.smoke:
        args.frames = min(args.frames, 4)
    if args.from_json:
        result = json.loads((args.out / "live_update.json").read_text())
    else:
        print(" | ".join(HEADER), flush=True)
        result = run(args)
    text = summary(result)
    print(text)
    write_text_atomic(args.out / "live_update.md", text + "\n")
    plot(result, args.out / "live_update.png")
    print(f"wrote {args.out}/live_update.md, .json and .png")


if __name__ == "__main__":
    main()
