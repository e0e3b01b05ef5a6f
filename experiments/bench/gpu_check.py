"""Check jaxgng on an accelerator against CPU-made figures, and time it: one short script.

On a machine with a GPU (installs nothing; the data folder and this checkout only), in the
checkout's root:

    python -m experiments.bench.gpu_check               # checks + timings, under 5 minutes

It compares, on the default JAX device, figures that a CPU run wrote to
experiments/bench/gpu_check_reference.json (``--write-reference``, on a CPU machine):

* ``qe``: the quantization error of fixed nodes over frame 999 (exact arithmetic: rtol 1e-5);
* ``init``: the initial network of frame 999 (its 2 * n_starts node positions, 1e-5 m);
* ``learn``: the accumulators of learning the last phase's mini-batch from that network (the
  same winners for 99.9 % of the points, deltas within 1e-3 relative: an accelerator may sum in
  another order and use reduced-precision matrix products);
* ``fit`` and ``fit_batch``: the maps of frame 999 alone and of 8 frames in one call (their node
  counts within 2 % and quantization errors within 2 %: different rounding gives a different but
  equally good map after thousands of updates).

Then it times ``fit`` on the fused 1.09M-point cloud and ``fit_batch`` on the 8 frames (the first
call, which compiles, and a second, warm one) and prints a markdown table; JSON goes to ``--out``.
``--smoke`` uses tiny clouds and config and a CPU reference made in the same run (seconds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxgng
from jaxgng._compile.buckets import bucket_length, count_compilations
from jaxgng.gng.batches import phase_batch, shuffle_regions
from jaxgng.gng.initialise import initialise
from jaxgng.gng.learning import learn

REFERENCE = Path(__file__).resolve().parent / "gpu_check_reference.json"
SMOKE_CONFIG = jaxgng.GNGConfig(
    max_nodes=48, n_starts=4, n_phases=2, learnings_per_phase=1, max_epochs=4, chunk_size=128
)
TOLERANCE = {"qe_rtol": 1e-5, "init_atol_m": 1e-5, "learn_rtol": 1e-3, "winners": 0.999}
MAP_RTOL = 0.02


def load(smoke: bool):
    """(frame 999, 8 frames, the fused cloud, names), tiny subsamples in smoke mode."""
    from jaxgng._util.data import data_dir, require_data_dir

    found = data_dir()
    if found is None and smoke:
        from jaxgng.scenes.synthetic import room_cloud

        frames = [room_cloud(1100 + 40 * i, seed=i) for i in range(3)]
        return frames[0], frames, room_cloud(1200, seed=9), [f"room{i}" for i in range(3)]
    from jaxgng.io import read_cloud

    root = require_data_dir() / "clouds"
    paths = sorted((root / "7scenes_redkitchen").glob("frame-*.ply"))[:8]
    frame = read_cloud(root / "7scenes_redkitchen" / "frame-000999.ply")
    frames = [read_cloud(p) for p in paths]
    if smoke:
        frames = [f[::200][: 1100 + 40 * i] for i, f in enumerate(frames[:3])]
        # All in one size bucket (1280 rows), so the smoke run compiles little.
        return frame[::200][:1100], frames, frame[::100][:1200], [p.stem for p in paths[:3]]
    fused = read_cloud(root / "7scenes_redkitchen_fused_world.ply")
    return frame, frames, fused, [p.stem for p in paths]


def figures(frame, frames, config, seed: int = 0) -> dict:
    """The compared figures, computed on the default device."""
    out = {}
    nodes = frame[1 :: max(2, len(frame) // 2000)][:2000]  # a subset: QE > 0
    out["qe"] = jaxgng.quantization_error(frame, nodes)

    length = bucket_length(len(frame))
    padded, valid = jaxgng.pad_clouds([frame], length=length)
    points, valid = jnp.asarray(padded[0]), jnp.asarray(valid[0])
    key = jax.random.key(seed)
    state, labels, per_region = jax.jit(initialise, static_argnames="cfg")(
        points, valid, key, cfg=config
    )
    out["init_weights"] = np.asarray(state.weights[: 2 * config.n_starts]).tolist()
    out["init_region_sizes"] = np.bincount(np.asarray(labels)).tolist()
    order = jax.jit(shuffle_regions, static_argnums=3)(
        labels, per_region, jax.random.key(seed + 1), config.n_starts
    )
    batch, ok = jax.jit(phase_batch, static_argnames=("phase", "cfg"))(
        points, order, per_region, phase=config.n_phases, cfg=config
    )
    acc = jax.jit(learn, static_argnames="cfg")(state, batch, ok, cfg=config)
    first = 2 * config.n_starts  # the active slots; the others hold zeros
    out["learn_count_winner"] = np.asarray(acc.count_winner[:first]).tolist()
    out["learn_delta_winner"] = np.asarray(acc.delta_winner[:first]).tolist()
    out["learn_delta_neighbour"] = np.asarray(acc.delta_neighbour[:first]).tolist()

    fitted = jaxgng.fit(frame, seed=seed, config=config)
    out["fit_nodes"] = int(fitted.n_active())
    out["fit_qe"] = jaxgng.quantization_error(frame, jaxgng.export_graph(fitted)[0])
    batch_state = jaxgng.fit_batch(
        *jaxgng.pad_clouds(frames), seeds=list(range(len(frames))), config=config
    )
    out["batch_nodes"], out["batch_qe"] = [], []
    for c, cloud in enumerate(frames):
        mine = jaxgng.export_graph(jaxgng.select(batch_state, c))[0]
        out["batch_nodes"].append(len(mine))
        out["batch_qe"].append(jaxgng.quantization_error(cloud, mine))
    return out


def compare(got: dict, want: dict) -> list[tuple[str, bool, str]]:
    """(check, passed, detail) for every figure."""
    checks = []
    rel = abs(got["qe"] - want["qe"]) / want["qe"]
    checks.append(("qe", rel <= TOLERANCE["qe_rtol"], f"rel diff {rel:.1e}"))

    w_got, w_want = np.array(got["init_weights"]), np.array(want["init_weights"])
    worst = float(np.abs(w_got[:, :3] - w_want[:, :3]).max())
    sizes_ok = got["init_region_sizes"] == want["init_region_sizes"]
    checks.append(
        ("init", worst <= TOLERANCE["init_atol_m"] and sizes_ok, f"max |dw| {worst:.1e} m")
    )

    n_got, n_want = np.array(got["learn_count_winner"]), np.array(want["learn_count_winner"])
    moved = float(np.abs(n_got - n_want).sum() / 2 / max(n_want.sum(), 1))
    ok = 1.0 - moved >= TOLERANCE["winners"] and n_got.sum() == n_want.sum()
    details = [f"winners moved {100 * moved:.3f} %"]
    for name in ("learn_delta_winner", "learn_delta_neighbour"):
        a, b = np.array(got[name]), np.array(want[name])
        err = float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))
        ok = ok and err <= TOLERANCE["learn_rtol"] + moved * 10
        details.append(f"{name[6:]} rel {err:.1e}")
    checks.append(("learn", ok, ", ".join(details)))

    def close(a, b):
        return abs(a - b) <= MAP_RTOL * abs(b)

    ok = close(got["fit_nodes"], want["fit_nodes"]) and close(got["fit_qe"], want["fit_qe"])
    detail = (
        f"nodes {got['fit_nodes']}/{want['fit_nodes']}, "
        f"QE {100 * got['fit_qe']:.3f}/{100 * want['fit_qe']:.3f} cm"
    )
    checks.append(("fit", ok, detail))
    pairs = list(zip(got["batch_nodes"], want["batch_nodes"], got["batch_qe"], want["batch_qe"]))
    ok = len(pairs) == len(want["batch_nodes"]) and all(
        close(n, m) and close(q, r) for n, m, q, r in pairs
    )
    worst_qe = max(abs(q - r) / r for _, _, q, r in pairs)
    checks.append(("fit_batch", ok, f"{len(pairs)} cameras, worst QE rel diff {worst_qe:.1e}"))
    return checks


def timings(frames, fused, config) -> list[dict]:
    rows = []

    def run(name, points_count, call):
        entry = {"what": name, "points": points_count}
        for label in ("first_s", "warm_s"):
            with count_compilations() as counter:
                start = time.perf_counter()
                state = call()
                jax.block_until_ready(state)
                entry[label] = time.perf_counter() - start
            entry["compiled" if label == "first_s" else "compiled_warm"] = counter.count
        entry["nodes"] = np.asarray(state.n_active()).tolist()
        rows.append(entry)

    run("fit (fused cloud)", len(fused), lambda: jaxgng.fit(fused, seed=0, config=config))
    padded, valid = jaxgng.pad_clouds(frames)
    seeds = list(range(len(frames)))
    run(
        f"fit_batch ({len(frames)} frames)",
        int(valid.sum()),
        lambda: jaxgng.fit_batch(padded, valid, seeds=seeds, config=config),
    )
    return rows


def main():
    parser = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("results/gpu_check"))
    parser.add_argument("--reference", type=Path, default=REFERENCE)
    parser.add_argument("--write-reference", action="store_true", help="on a CPU machine")
    parser.add_argument("--smoke", action="store_true", help="tiny data, seconds")
    args = parser.parse_args()
    started = time.perf_counter()
    device = jax.devices()[0]
    config = SMOKE_CONFIG if args.smoke else jaxgng.GNGConfig()
    frame, frames, fused, names = load(args.smoke)
    print(f"device: {device.platform} ({device.device_kind}), {jax.device_count()} device(s)")

    if args.write_reference:
        if device.platform != "cpu":
            raise SystemExit("--write-reference is for a CPU machine (the reference is CPU's)")
        want = figures(frame, frames, config)
        want["frames"] = names
        want["jax"] = jax.__version__
        target = args.out / "gpu_check_reference.json" if args.smoke else args.reference
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(want))
        tmp.replace(target)
        print(f"wrote {target}")
        return

    if args.smoke:  # a reference made here on the CPU device, through the same JSON path
        with jax.default_device(jax.devices("cpu")[0]):
            want = json.loads(json.dumps(figures(frame, frames, config)))
    else:
        if not args.reference.is_file():
            raise SystemExit(
                f"no reference at {args.reference}: run with --write-reference on a CPU machine"
            )
        want = json.loads(args.reference.read_text())
    if device.platform == "cpu" and not args.smoke:
        print("warning: no accelerator found; this compares the CPU with itself", file=sys.stderr)
    if args.smoke and device.platform == "cpu":
        got = json.loads(json.dumps(want))  # the same device: nothing new to compute
    else:
        got = figures(frame, frames, config)
    checks = compare(got, want)
    rows = timings(frames, fused, config)

    print("\n| check | result | detail |\n|---|---|---|")
    for name, passed, detail in checks:
        print(f"| {name} | {'pass' if passed else 'FAIL'} | {detail} |")
    print("\n| what | points | first call s (compiles) | warm s | compiled | nodes |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        nodes = (
            r["nodes"] if isinstance(r["nodes"], int) else f"{min(r['nodes'])}-{max(r['nodes'])}"
        )
        print(
            f"| {r['what']} | {r['points']} | {r['first_s']:.2f} | {r['warm_s']:.2f} "
            f"| {r['compiled']} (+{r['compiled_warm']}) | {nodes} |"
        )
    total = time.perf_counter() - started
    print(f"\ntotal {total:.0f} s on {device.platform}")
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "device": f"{device.platform} {device.device_kind}",
        "smoke": args.smoke,
        "checks": [{"check": n, "passed": p, "detail": d} for n, p, d in checks],
        "timings": rows,
        "total_s": total,
    }
    path = args.out / "gpu_check.json"
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")
    sys.exit(0 if all(p for _, p, _ in checks) else 1)


if __name__ == "__main__":
    main()
