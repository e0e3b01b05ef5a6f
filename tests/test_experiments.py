"""Experiment scripts run end to end in smoke mode (seconds to minutes, generated data).

Every script runs as a module from the repository root, ``python -m experiments.GROUP.NAME``
(``run_module``), as the README shows; the example runs as ``python examples/quickstart.py``.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def run(*args, timeout=600) -> subprocess.CompletedProcess:
    """``python ARGS`` in the repository root; fail with its stderr's tail."""
    done = subprocess.run(
        [sys.executable, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done


def run_module(module, out, *args, writes=()):
    """``python -m experiments.MODULE --smoke --out OUT ARGS``: the JSON it wrote, ``writes``'s
    first name (or None); every file in ``writes`` must be there and not empty."""
    run("-m", f"experiments.{module}", "--smoke", "--out", out, *args)
    for name in writes:
        assert (Path(out) / name).stat().st_size > 0, name
    return json.loads((Path(out) / writes[0]).read_text()) if writes else None


def test_exact_truth_times_a_set_after_its_compilation(monkeypatch):
    """A set whose build compiles programs is built again and the compiled call is timed."""
    import jax
    import jax.numpy as jnp

    import jaxgng
    from experiments.studies.exact_truth import warm_build_map

    calls = []
    program = jax.jit(lambda x: x * 3.0 + 1.0)

    def build(clouds, **kwargs):  # compiles a new program on its first call only
        calls.append(kwargs)
        return program(jnp.asarray(clouds[0]))

    monkeypatch.setattr(jaxgng, "build_map", build)
    cloud = np.arange(7, dtype=np.float32) + 0.5  # a shape no other test compiles for
    result, seconds, first = warm_build_map([cloud], seed=4)
    assert len(calls) == 2 and calls[0] == calls[1] == {"seed": 4}
    assert first["programs_built"] + first["programs_read"] >= 1 and seconds > 0
    np.testing.assert_allclose(np.asarray(result), cloud * 3.0 + 1.0)
    calls.clear()
    _, _, again = warm_build_map([cloud], seed=4)  # nothing new to compile: built once
    assert len(calls) == 1 and again is None


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
@pytest.mark.parametrize(
    "module, outputs",
    [
        ("bench.bench_fit", ["bench_fit.json", "bench_fit.md"]),
        ("studies.beta_choice", ["beta.json", "beta.md"]),
        ("studies.core_choices", ["core_choices.json", "core_choices.md"]),
        ("studies.small_clouds", ["small_clouds.json", "small_clouds.md"]),
    ],
)
def test_script_smoke(tmp_path, module, outputs):
    rows = run_module(module, tmp_path, writes=outputs)
    if module == "bench.bench_fit":  # one row per cloud, one run per configuration
        runs = rows["fits"][0]["runs"]
        assert runs["jaxgng"]["qe"] == runs["full search"]["qe"]  # the same map, faster
        rows = list(runs.values())
    rows = rows.get("records", rows) if isinstance(rows, dict) else rows
    assert rows and all(r.get("qe", r.get("qe_mean", 0)) > 0 for r in rows)


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_table7_smoke(tmp_path):
    result = run_module("paper.table7_multicamera", tmp_path, writes=["table7.json", "table7.md"])
    table = {row["method"]: row for row in result["table"]}
    # the synthetic truth is exact: no poses overlap the clouds better than the true ones
    truth = table["the ground-truth poses themselves (no method)"]["mean_overlap_1cm"]
    assert all(row["mean_overlap_1cm"] <= truth + 0.005 for row in table.values()), table


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_bench_first_fit_smoke(tmp_path):
    result = run_module("bench.bench_first_fit", tmp_path, writes=["first_fit.json"])
    assert all(len(runs) == 2 for runs in result["runs"].values())
    assert result["same_map"]  # prepared side by side or not, compiled or read: one map


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_posegraph_variants_smoke(tmp_path):
    table = run_module("studies.posegraph_variants", tmp_path, writes=["variants.json"])["table"]
    assert [row["variant"] for row in table][:2] == ["greedy", "pose graph (library)"]
    assert len(table) == 6 and all(row["cameras"] == 2 for row in table)
    assert all(np.isfinite(row["max_translation_cm"]) for row in table), table
    # the clean room: greedy (the start of every variant) places both cameras within a few cm
    assert table[0]["max_translation_cm"] < 5, table


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_quickstart_writes_a_picture(tmp_path):
    done = run("examples/quickstart.py", "--out", tmp_path, "--points", "8000")
    assert "2000 nodes" in done.stdout or "nodes" in done.stdout
    assert (tmp_path / "map.png").stat().st_size > 10_000


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_stage_times_smoke(tmp_path):
    record = run_module("bench.stage_times", tmp_path, "--repeats", "1", writes=["room_smoke.json"])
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
    (result,) = run_module(
        "studies.ground_truth_check", tmp_path, writes=["ground_truth_check.json"]
    )
    good = [p for p in result["pairs"] if p["converged"]]
    assert len(good) >= 4, result["pairs"]
    assert np.median([p["optimum_from_truth_deg"] for p in good]) < 0.2
    assert np.median([p["optimum_from_truth_m"] for p in good]) < 0.01
    assert result["loops"] and all(loop["m"] < 0.01 for loop in result["loops"])


def test_exact_truth_smoke(tmp_path, data_dir):
    """experiments.studies.exact_truth --smoke: three ICL-NUIM cameras, clean depth, exact truth."""
    del data_dir  # the script reads it; the fixture fails under CI when it is missing
    result = run_module("studies.exact_truth", tmp_path, writes=["exact_truth.json"])
    assert (tmp_path / "exact_truth.md").read_text().count("|") > 20
    trials = result["trials"]
    default = next(t for t in trials if t["method"] == "default")
    assert default["status"].count("reference") == 1
    for camera in default["cameras"]:  # the README's example set: every camera, right
        assert camera["placed"], default["reasons"]
        assert camera["rotation_deg"] < 0.5 and camera["translation_m"] < 0.02, camera
    floor = next(t for t in trials if t["method"] == "floor")
    assert all(c["rotation_deg"] < 0.5 for c in floor["cameras"])


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_large_clouds_script_smoke(tmp_path):
    rows = run_module("bench.large_clouds", tmp_path, "--seeds", "2", writes=["large_clouds.json"])
    assert [r["points"] for r in rows] == [20_000, 60_000]
    for row in rows:
        assert row["runs"]["all points"]["qe_ratio"] == 1.0
        assert all(fit["qe_mean"] > 0 for fit in row["runs"].values())


def test_bench_assign_smoke(tmp_path):
    row = run_module("bench.bench_assign", tmp_path, "--repeats", "1", writes=["bench_assign.json"])
    assert row["same_index"] and row["same_distance"] and row["assign_s"] > 0


# Minutes each (they compile the batched, sharded and accelerator paths): in the slow run.
@pytest.mark.slow
@pytest.mark.parametrize("module", ["bench.bench_scale", "bench.gpu_check"])
def test_scale_scripts_smoke(module, tmp_path):
    done = run("-m", f"experiments.{module}", "--smoke", "--out", tmp_path)
    assert "|" in done.stdout  # the markdown table
    assert list(tmp_path.glob("*.json"))


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_table6_smoke(tmp_path):
    run_module("paper.table6_calibration", tmp_path, writes=["table6.json", "table6.md"])
    assert (tmp_path / "table6.md").read_text().count("| synthetic |") == 5
    assert list(tmp_path.glob("pair_*.png"))


@pytest.mark.slow
def test_pair_hypotheses_smoke(tmp_path):
    result = run_module(
        "studies.pair_hypotheses", tmp_path, writes=["pair_hypotheses.json", "pair_hypotheses.md"]
    )
    assert "| synthetic | 6 |" in (tmp_path / "pair_hypotheses.md").read_text()
    records = result["records"]
    assert len(records) == 6 and all(r["hypotheses"] for r in records)


@pytest.mark.slow  # a minute of fits: python -m pytest -q -m slow
def test_live_update_smoke(tmp_path):
    result = run_module(
        "studies.live_update", tmp_path, "--frames", "3", writes=["live_update.json"]
    )
    assert len(result["records"]) == 3 and result["compilations"] == 0
    later = result["records"][1:]
    assert all(r["pair_qe"] > 0 and r["carried_qe"] > 0 and r["pair_s"] > 0 for r in later)
    assert (tmp_path / "live_update.png").stat().st_size > 0
    assert "carried along 3 frames" in (tmp_path / "live_update.md").read_text()


def _table_rows(text):
    return [line for line in text.splitlines() if line.startswith("| ")]


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
@pytest.mark.parametrize("module", ["paper.table4_gng_methods", "paper.table5_voxel_octree"])
def test_table4_and_5_smoke_resume_and_report(module, tmp_path):
    def table(*args, smoke=True):
        command = [sys.executable, "-m", f"experiments.{module}", *(["--smoke"] * smoke)]
        return subprocess.run(
            [*command, "--out", str(tmp_path), *args],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=ROOT,
        )

    result = table()
    assert result.returncode == 0, result.stderr[-2000:]
    assert "| method |" in result.stdout
    assert list(tmp_path.glob("*.json")) and list(tmp_path.glob("*.png"))
    # --resume keeps every record of the finished run: nothing is fitted again, same table.
    again = table("--resume")
    assert again.returncode == 0, again.stderr[-2000:]
    assert " qe " not in again.stdout.replace("skipped", "")
    assert _table_rows(result.stdout) == _table_rows(again.stdout)
    if "table4" in module:  # the tables again from the JSON alone
        report = table("--report-only")
        assert report.returncode == 0, report.stderr[-2000:]
        assert _table_rows(result.stdout) == _table_rows(report.stdout)
    # ... but not the records of other settings.
    other = table("--resume", smoke=False)
    assert other.returncode != 0 and "settings" in other.stderr


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_qe_diagnosis_traces_are_the_library_runs(tmp_path, monkeypatch, capsys):
    """The diagnosis measures standard_gng and fit themselves, not look-alikes.

    Its smoke mode runs in this process (its main()), so that the library calls below reuse
    the programs it compiled.
    """
    import jaxgng
    from experiments.studies import qe_diagnosis as script
    from jaxgng.baselines import StandardGNGConfig, standard_gng
    from jaxgng.scenes.synthetic import room_cloud

    monkeypatch.setattr(sys, "argv", ["qe_diagnosis", "--smoke", "--out", str(tmp_path)])
    script.main()
    assert "first reaching M nodes" in capsys.readouterr().out
    records = json.loads((tmp_path / "qe_diagnosis.json").read_text())["records"]
    standard, ours = records
    cloud = room_cloud(4000, seed=0)
    state = standard_gng(cloud, seed=0, config=StandardGNGConfig(max_nodes=100))
    qe = jaxgng.quantization_error(cloud, jaxgng.export_graph(state)[0])
    assert standard["end"]["qe"] == pytest.approx(qe, rel=1e-4)
    assert standard["first_full"]["samples"] <= standard["end"]["samples"]
    assert standard["samples_at_full_size"] == (
        standard["end"]["samples"] - standard["first_full"]["samples"]
    )
    cfg = jaxgng.GNGConfig(max_nodes=100, n_starts=10, n_phases=4)
    fitted = jaxgng.export_graph(jaxgng.fit(cloud, seed=0, config=cfg))[0]
    at_stop = [p for p in ours["phases"] if not p["after_stop"]][-1]
    assert at_stop["qe"] == pytest.approx(jaxgng.quantization_error(cloud, fitted), rel=1e-4)
    assert at_stop["nodes"] == len(fitted)
    assert any(p["after_stop"] for p in ours["phases"])  # the extra epoch ran
