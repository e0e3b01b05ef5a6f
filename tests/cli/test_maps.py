"""jaxgng.cli.maps: ``jaxgng fit`` and ``jaxgng register`` end to end: saved maps,
continued maps, segments, NaN rows, xyz-only inputs, full disks and races for an output."""

import json

import numpy as np
import pytest

import jaxgng
from jaxgng import registration as reg
from jaxgng.cli import main
from jaxgng.io import save_map
from jaxgng.scenes.synthetic import room_cloud
from tests.helpers import files, pose_errors, rigid, run


def test_fit_then_register_the_saved_map(tmp_path, capsys):
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    cloud = write_cloud(tmp_path / "room.ply", room_cloud(5000, seed=1))
    out, png = tmp_path / "room.npz", tmp_path / "room.png"
    code, stdout, _ = run(
        capsys, "fit", cloud, "-o", out, "--png", png, "--max-nodes", 150, "--json"
    )
    assert code == 0
    summary = json.loads(stdout)
    assert 2 < summary["nodes"] <= 150 and out.is_file() and png.is_file()
    assert summary["quantization_error_m"] > 0

    code, stdout, _ = run(capsys, "register", out, out, "--json")
    assert code == 0
    result = json.loads(stdout)
    assert result["success"] and result["fitness"] > 0.9
    np.testing.assert_allclose(result["transform"], np.eye(4), atol=1e-3)
    code, stdout, _ = run(capsys, "register", out, out, "--refinement", "colored_icp", "--json")
    assert code == 0 and json.loads(stdout)["refinement"] == "colored_icp"
    code, _, stderr = run(capsys, "register", out, out, "--refinement", "icp")
    assert code == 2 and "--refinement" in stderr

    code, stdout, _ = run(capsys, "fit", cloud, "-o", out, "--max-nodes", 150)
    assert code == 1
    code, stdout, _ = run(capsys, "fit", cloud, "-o", out, "--max-nodes", 150, "--force")
    assert code == 0 and "nodes" in stdout


def test_fit_drops_nan_rows_once_and_every_step_uses_the_rest(tmp_path, capsys):
    from jaxgng._util.open3d import open3d
    from jaxgng.io import load_map
    from jaxgng.scenes.synthetic import room_cloud

    cloud = room_cloud(5000, seed=1).astype(np.float64)  # the size bucket fitted above
    cloud[[5, 77, 1000, 2500, 4999], [0, 1, 2, 0, 1]] = [np.nan, np.inf, np.nan, -np.inf, np.nan]
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[:, :3]))
    pcd.colors = o3d.utility.Vector3dVector(cloud[:, 3:])
    path = tmp_path / "holes.ply"
    assert o3d.io.write_point_cloud(str(path), pcd)
    out = tmp_path / "holes.npz"
    code, stdout, stderr = run(capsys, "fit", path, "-o", out, "--max-nodes", 150, "--json")
    assert code == 0, stderr
    assert "dropped 5 of 5000 points holding NaN or Inf" in stderr
    summary = json.loads(stdout)
    assert summary["points"] == 4995 and np.isfinite(summary["quantization_error_m"])
    assert np.all(np.isfinite(np.asarray(load_map(out).weights)))


def test_register_refuses_mixed_colour_inputs_before_fitting(tmp_path, capsys, monkeypatch):
    import jaxgng
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    def no_fit(*args, **kwargs):
        raise AssertionError("fitted before refusing")

    monkeypatch.setattr(jaxgng, "fit", no_fit)
    cloud = room_cloud(4000, seed=3)
    coloured = write_cloud(tmp_path / "rgb.ply", cloud)
    plain = write_cloud(tmp_path / "xyz.ply", cloud[:, :3])
    code, _, stderr = run(capsys, "register", coloured, plain)
    assert code == 1 and "both have colours or both have none" in stderr, stderr


def test_the_loser_of_a_race_for_an_output_is_told_about_force(tmp_path, capsys, monkeypatch):
    import jaxgng
    from jaxgng.gng.fitting import FitInfo
    from jaxgng.gng.state import GNGState
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    out = tmp_path / "m.npz"

    def fit_while_another_process_writes(points, **kwargs):
        out.write_bytes(b"written by another process")
        m = 8
        state = GNGState(
            weights=np.asarray(points[:m], np.float32),
            error=np.zeros(m, np.float32),
            active=np.ones(m, bool),
            edges=np.zeros((m, m), bool),
            fresh=np.zeros(m, bool),
        )
        return state, FitInfo(epochs=1, nodes=m, reached_capacity=False, n_points=len(points))

    monkeypatch.setattr(jaxgng, "fit", fit_while_another_process_writes)
    cloud = write_cloud(tmp_path / "c.ply", room_cloud(4000, seed=4))
    code, _, stderr = run(capsys, "fit", cloud, "-o", out)
    assert code == 1 and "--force" in stderr and "overwrite=True" not in stderr, stderr
    assert str(out) in stderr
    assert out.read_bytes() == b"written by another process"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.ply", "m.npz"]


def test_fit_continues_a_saved_map(tmp_path, capsys):
    import jaxgng
    from jaxgng.io import load_map, write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    room = room_cloud(16000, seed=1)  # x spans 0 .. 4 m
    first = write_cloud(tmp_path / "first.ply", room[room[:, 0] < 2.5])
    later = room[room[:, 0] > 1.5]  # the camera moved: part old ground, part new
    second = write_cloud(tmp_path / "second.ply", later)
    old = tmp_path / "first.npz"
    assert run(capsys, "fit", first, "-o", old, "--max-nodes", 150)[0] == 0
    new = tmp_path / "second.npz"
    code, stdout, _ = run(capsys, "fit", second, "-o", new, "--init", old, "--seed", 3, "--json")
    assert code == 0  # --max-nodes defaults to the map's capacity
    summary = json.loads(stdout)
    assert summary["continued_from"] == str(old) and 2 < summary["nodes"] <= 150
    state, meta = load_map(new, return_meta=True)
    assert meta["continued_from"] == str(old) and meta["max_nodes"] == 150
    # the command's map is the library's, bit for bit
    cloud = jaxgng.io.read_cloud(second)
    want = jaxgng.fit(cloud, seed=3, config=jaxgng.GNGConfig(max_nodes=150), init=load_map(old))
    for got, expected in zip(jax_leaves(state), jax_leaves(want)):
        np.testing.assert_array_equal(got, expected)

    # mistakes: each named before any fit, nothing written
    bad = tmp_path / "bad.npz"
    for argv, message in [
        (["--init", tmp_path / "missing.npz"], "does not exist"),
        (["--init", first], "(.npz)"),
        (["--init", old, "--max-nodes", 200], "--max-nodes 150"),
    ]:
        code, _, stderr = run(capsys, "fit", second, "-o", bad, *argv)
        assert code != 0 and message in stderr, (argv, stderr)
        assert not bad.exists()
    (tmp_path / "junk.npz").write_bytes(b"not a map")
    code, _, stderr = run(capsys, "fit", second, "-o", bad, "--init", tmp_path / "junk.npz")
    assert code != 0 and "--init" in stderr and not bad.exists()
    xyz = write_cloud(tmp_path / "xyz.ply", later[:, :3])
    code, _, stderr = run(capsys, "fit", xyz, "-o", bad, "--init", old)
    assert code != 0 and "features" in stderr and not bad.exists()


def jax_leaves(state):
    import jax

    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(state)]


def test_fit_writes_segments_and_keeps_existing_files(tmp_path, capsys):
    from jaxgng.io import read_cloud, write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    source = write_cloud(tmp_path / "room.ply", room_cloud(5000, seed=1))
    out, seg, png = tmp_path / "room.npz", tmp_path / "seg.ply", tmp_path / "room.png"
    argv = ["fit", source, "-o", out, "--segments", seg, "--png", png, "--max-nodes", 150]
    code = main([str(a) for a in argv + ["--json"]])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and out.is_file() and seg.is_file() and png.is_file()
    cloud = read_cloud(source)
    written = read_cloud(seg)
    np.testing.assert_allclose(written[:, :3], cloud[:, :3])
    # every point has the colour of its nearest node's segment
    nodes, edges = jaxgng.export_graph(jaxgng.load_map(out))
    owner, _ = jaxgng.assign(cloud, nodes)
    want = jaxgng.segment_colors(jaxgng.clusters(nodes, edges))[owner]
    np.testing.assert_allclose(written[:, 3:], want, atol=1 / 255)
    assert summary["segments"] == int(jaxgng.clusters(nodes, edges).max() + 1)

    before = seg.read_bytes()
    out.unlink()
    code = main([str(a) for a in argv])
    assert code == 1 and "exists; pass --force" in capsys.readouterr().err
    assert seg.read_bytes() == before and not out.exists()  # nothing written half-way
    code = main([str(a) for a in argv[:4] + ["--segments", tmp_path / "seg.txt"]])
    assert code == 1 and "cloud file name" in capsys.readouterr().err


@pytest.mark.xdist_group("room_fit_150")  # compiles the fit that the jaxgng processes below read
def test_fit_onto_a_full_disk_exits_non_zero_and_writes_nothing(room, tmp_path, full_disk, capsys):
    """The probe: ``jaxgng fit CLOUD -o m.npz --segments FULL/seg.pcd``."""
    out = tmp_path / "m.npz"
    code, stdout, stderr = run(
        capsys, "fit", room, "-o", out, "--segments", full_disk / "seg.pcd", "--max-nodes", 150
    )
    assert code == 1 and "seg.pcd failed, so it was not written" in stderr, stderr
    assert "wrote" not in stdout
    assert not out.exists() and files(full_disk) == [] and files(tmp_path) == ["full"]


def test_init_of_a_small_saved_graph_is_worded_in_the_options_of_the_command(
    room, tmp_path, capsys, no_work
):
    small = save_map(
        tmp_path / "small.npz",
        (np.random.default_rng(0).uniform(0, 1, (10, 6)).astype(np.float32), [[0, 1]]),
    )
    code, _, stderr = run(capsys, "fit", room, "-o", tmp_path / "m.npz", "--init", small)
    assert code == 1 and "--init" in stderr and "fit the cloud afresh" in stderr, stderr
    assert "--max-nodes" not in stderr and "n_starts" not in stderr
    code, _, stderr = run(capsys, "fit", room, "-o", tmp_path / "m.npz", "--max-nodes", 20)
    assert code == 1 and "--max-nodes 100 or more" in stderr and "n_starts" not in stderr


# --- xyz-only (colourless) points, issue 15 item 4 -------------------------------------------


@pytest.mark.xdist_group("default_fit_50k")  # the group of tests/registration/test_pipeline.py
def test_cli_registers_xyz_only_maps(tmp_path, capsys, room_maps):
    from jaxgng import cli
    from jaxgng.io import save_map

    truth = rigid(130.0, [0.3, -1.0, 0.5], [0.6, -0.4, 0.5])
    source, target = room_maps[0][:, :3], reg.transform_points(room_maps[1][:, :3], truth)
    paths = [tmp_path / "a.npz", tmp_path / "b.npz"]
    for path, nodes in zip(paths, (source, target)):
        save_map(path, (nodes.astype(np.float32), np.zeros((0, 2), np.int32)))
    code = cli.main(["register", *map(str, paths), "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(out)
    assert summary["success"] and summary["refinement"] == "gicp"
    # the sensor sits at the origin of both frames here, unlike the viewpoints of the API test
    rotation_error, translation_error = pose_errors(np.array(summary["transform"]), truth)
    assert rotation_error < 2.0 and translation_error < 0.03, (rotation_error, translation_error)


@pytest.mark.xdist_group("default_fit_50k")  # the group of tests/registration/test_pipeline.py
def test_cli_refuses_what_xyz_only_plys_cannot_do_before_fitting(tmp_path, capsys, monkeypatch):
    from jaxgng import cli
    from jaxgng.io import write_cloud

    def no_fit(*args, **kwargs):
        raise AssertionError("fitted before refusing")

    monkeypatch.setattr(jaxgng, "fit", no_fit)
    source = write_cloud(tmp_path / "a.ply", room_cloud(6000, seed=5)[:, :3])
    coloured = write_cloud(tmp_path / "c.ply", room_cloud(6000, seed=6))
    code = cli.main(["register", str(source), str(source), "--refinement", "colored_icp"])
    _, err = capsys.readouterr()
    assert code == 1 and "--refinement colored_icp needs colours" in err
    code = cli.main(["register", str(source), str(coloured)])
    _, err = capsys.readouterr()
    assert code == 1 and "both have colours or both have none" in err


@pytest.mark.xdist_group("default_fit_50k")  # the group of tests/registration/test_pipeline.py
@pytest.mark.slow
def test_cli_registers_xyz_only_plys(tmp_path, capsys):
    from jaxgng import cli
    from jaxgng.io import write_cloud

    cloud = room_cloud(6000, seed=5)[:, :3]
    truth = rigid(25.0, [0, 0, 1], [0.2, -0.1, 0.05])
    source = write_cloud(tmp_path / "a.ply", cloud)
    target = write_cloud(tmp_path / "b.ply", reg.transform_points(cloud, truth).astype(np.float32))
    code = cli.main(["register", str(source), str(target), "--max-nodes", "300", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(out)
    assert summary["success"] and summary["refinement"] == "gicp"
    rotation_error, translation_error = pose_errors(np.array(summary["transform"]), truth)
    assert rotation_error < 2.0 and translation_error < 0.03, (rotation_error, translation_error)
