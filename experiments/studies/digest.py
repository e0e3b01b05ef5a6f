"""A digest of maps, registrations and calibrations, to show a change keeps them bit for bit.

Hashes (SHA-256, first 16 hex digits) of ``fit`` on frame-000999, ``register`` of the maps of
frames 0 and 300, and ``build_map`` (verified, greedy, joint: poses, merged nodes, edges and
cloud, and the cameras' report without its timings) on five 7-Scenes frames. Run it before and
after a change on the same machine and compare the JSON files:

    python -m experiments.studies.digest --out results/digest_before.json
    python -m experiments.studies.digest --out results/digest_after.json
"""

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np

import jaxgng
from jaxgng._util.data import require_data_dir

FRAMES = ["frame-000000", "frame-000300", "frame-000450", "frame-000850", "frame-000999"]
STRATEGIES = ["verified", "greedy", "joint"]


def digest(*arrays) -> str:
    """SHA-256 of the arrays' dtypes, shapes and bytes, first 16 hex digits."""
    h = hashlib.sha256()
    for array in arrays:
        array = np.ascontiguousarray(np.asarray(array))
        h.update(str(array.dtype).encode())
        h.update(str(array.shape).encode())
        h.update(array.tobytes())
    return h.hexdigest()[:16]


def main():
    parser = argparse.ArgumentParser(prog=f"python -m {__spec__.name}", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("results/digest.json"))
    args = parser.parse_args()
    folder = require_data_dir() / "clouds" / "7scenes_redkitchen"
    clouds = [np.asarray(jaxgng.read_cloud(folder / f"{f}.ply"), np.float32) for f in FRAMES]
    out = {}
    state = jaxgng.fit(clouds[4], seed=0)
    out["fit"] = digest(state.weights, state.edges, state.active, state.error)
    source, _ = jaxgng.export_graph(jaxgng.fit(clouds[0], seed=1))
    target, _ = jaxgng.export_graph(jaxgng.fit(clouds[1], seed=1))
    pair = jaxgng.register(source, target, seed=0)
    out["register"] = digest(pair.transform, np.float64(pair.fitness), np.float64(pair.inlier_rmse))
    for refine in STRATEGIES:
        result = jaxgng.build_map(clouds, seed=0, refine=refine)
        poses = np.stack([np.full((4, 4), np.nan) if p is None else p for p in result.poses])
        out[f"build_map_{refine}"] = digest(
            poses, result.merged_nodes, result.merged_edges, result.merged_cloud
        )
        report = [{k: v for k, v in c.items() if "second" not in k} for c in result.cameras]
        text = json.dumps(report, default=str, sort_keys=True).encode()
        out[f"build_map_{refine}_cameras"] = hashlib.sha256(text).hexdigest()[:16]
    print(json.dumps(out, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
