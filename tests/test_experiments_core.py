"""Experiment scripts run end to end in smoke mode (seconds, generated data)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def run_smoke(script, out):
    """Run ``experiments/SCRIPT --smoke --out OUT``; fail with its stderr's tail."""
    done = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), "--smoke", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
@pytest.mark.parametrize(
    "script, outputs",
    [
        ("bench_fit.py", ["bench_fit.md", "bench_fit.json"]),
        ("beta_choice.py", ["beta.md", "beta.json"]),
        ("core_choices.py", ["core_choices.md", "core_choices.json"]),
        ("small_clouds.py", ["small_clouds.md", "small_clouds.json"]),
    ],
)
def test_script_smoke(tmp_path, script, outputs):
    run_smoke(script, tmp_path)
    for name in outputs:
        assert (tmp_path / name).stat().st_size > 0
    rows = json.loads((tmp_path / outputs[1]).read_text())
    if script == "bench_fit.py":  # one row per cloud, one run per configuration
        runs = rows["fits"][0]["runs"]
        assert runs["jaxgng"]["qe"] == runs["full search"]["qe"]  # the same map, faster
        rows = list(runs.values())
    rows = rows.get("records", rows) if isinstance(rows, dict) else rows
    assert rows and all(r.get("qe", r.get("qe_mean", 0)) > 0 for r in rows)


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_table7_smoke(tmp_path):
    run_smoke("table7_multicamera.py", tmp_path)
    assert (tmp_path / "table7.md").stat().st_size > 0
    table = {
        row["method"]: row for row in json.loads((tmp_path / "table7.json").read_text())["table"]
    }
    # the synthetic truth is exact: no poses overlap the clouds better than the true ones
    truth = table["the ground-truth poses themselves (no method)"]["mean_overlap_1cm"]
    assert all(row["mean_overlap_1cm"] <= truth + 0.005 for row in table.values()), table


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_bench_first_fit_smoke(tmp_path):
    run_smoke("bench_first_fit.py", tmp_path)
    result = json.loads((tmp_path / "first_fit.json").read_text())
    assert all(len(runs) == 2 for runs in result["runs"].values())
    assert result["same_map"]  # prepared side by side or not, compiled or read: one map


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_posegraph_variants_smoke(tmp_path):
    run_smoke("posegraph_variants.py", tmp_path)
    table = json.loads((tmp_path / "variants.json").read_text())["table"]
    assert [row["variant"] for row in table][:2] == ["greedy", "pose graph (library)"]
    assert len(table) == 6 and all(row["cameras"] == 2 for row in table)
    assert all(np.isfinite(row["max_translation_cm"]) for row in table), table
    # the clean room: greedy (the start of every variant) places both cameras within a few cm
    assert table[0]["max_translation_cm"] < 5, table


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_quickstart_writes_a_picture(tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments/quickstart.py"),
            "--out",
            str(tmp_path),
            "--points",
            "8000",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "2000 nodes" in done.stdout or "nodes" in done.stdout
    assert (tmp_path / "map.png").stat().st_size > 10_000


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_stage_times_smoke(tmp_path):
    done = subprocess.run(
        [sys.executable, str(ROOT / "experiments/stage_times.py"), "--smoke", "--repeats", "1"]
        + ["--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    record = json.loads((tmp_path / "room_smoke.json").read_text())
    stages = record["stages_s"]
    assert list(stages)[:2] == ["initialise", "epoch 1 shuffle"] and "epoch 1 phase 4" in stages
    # the stages are the whole fit, and the map beats 256 random points of the same cloud
    import jaxgng
    from jaxgng.scenes.synthetic import room_cloud

    assert abs(sum(stages.values()) - record["fit_s"][0]) < 1e-6
    cloud = room_cloud(12_000, seed=0)
    sample = cloud[np.random.default_rng(0).choice(len(cloud), 256, replace=False)]
    assert record["nodes"] == 256 and 0 < record["qe"] < jaxgng.quantization_error(cloud, sample)


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_ground_truth_check_finds_an_exact_truth(tmp_path):
    # the synthetic room without noise: the truth is the clouds' optimum, and the check says so
    run_smoke("ground_truth_check.py", tmp_path)
    (result,) = json.loads((tmp_path / "ground_truth_check.json").read_text())
    good = [p for p in result["pairs"] if p["converged"]]
    assert len(good) >= 4, result["pairs"]
    assert np.median([p["optimum_from_truth_deg"] for p in good]) < 0.2
    assert np.median([p["optimum_from_truth_m"] for p in good]) < 0.01
    assert result["loops"] and all(loop["m"] < 0.01 for loop in result["loops"])


def test_exact_truth_smoke(tmp_path, data_dir):
    """experiments/exact_truth.py --smoke: three ICL-NUIM cameras, clean depth, exact truth."""
    del data_dir  # the script reads it; the fixture fails under CI when it is missing
    run_smoke("exact_truth.py", tmp_path)
    assert (tmp_path / "exact_truth.md").read_text().count("|") > 20
    trials = json.loads((tmp_path / "exact_truth.json").read_text())["trials"]
    default = next(t for t in trials if t["method"] == "default")
    assert default["status"].count("reference") == 1
    for camera in default["cameras"]:  # the README's example set: every camera, right
        assert camera["placed"], default["reasons"]
        assert camera["rotation_deg"] < 0.5 and camera["translation_m"] < 0.02, camera
    floor = next(t for t in trials if t["method"] == "floor")
    assert all(c["rotation_deg"] < 0.5 for c in floor["cameras"])
