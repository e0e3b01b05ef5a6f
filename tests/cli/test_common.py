"""jaxgng.cli.common: what every command checks before any work: damaged inputs (the fault
suite: clouds, RGB-D views, intrinsics, gravity, maps) are refused naming the file, NaN rows
dropped and counted, and an output that is an input, or in a read-only place, is refused;
nothing is written."""

import os
import subprocess

import numpy as np
import pytest

from jaxgng.cli import main
from jaxgng.io import save_map
from tests.helpers import INTRINSICS, cloud_points, cut, files, run, small_state, write_open3d_cloud
from tests.helpers import mount_tmpfs as _mount_tmpfs


def listing(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.err


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_every_command_gets_the_finite_rows_and_says_how_many_it_dropped(
    tmp_path, capsys, monkeypatch, suffix
):
    import jaxgng
    import jaxgng.calibration.build

    seen = []

    def record(points, *args, **kwargs):
        seen.append(np.asarray(points) if not isinstance(points, list) else points)
        raise AssertionError("recorded")

    monkeypatch.setattr(jaxgng, "fit", record)
    monkeypatch.setattr(jaxgng.calibration.build, "build_map", record)
    xyz, rgb = cloud_points()
    xyz[[3, 50]] = [np.nan, 0, 0], [0, np.inf, 0]
    holes = write_open3d_cloud(tmp_path / f"holes{suffix}", xyz, rgb)
    whole = write_open3d_cloud(tmp_path / f"whole{suffix}", *cloud_points(seed=1))
    for argv in (
        ["fit", holes, "-o", tmp_path / "m.npz"],
        ["register", holes, whole],
        ["calibrate", holes, whole, "-o", tmp_path / "out"],
    ):
        code, err = run_cli(capsys, *argv)
        assert "dropped 2 of 300 points holding NaN or Inf" in err, err
    fitted = [seen[0], seen[1], seen[2][0]]
    for points in fitted:
        assert points.shape == (298, 6) and np.all(np.isfinite(points))
        np.testing.assert_allclose(points[:, :3], np.delete(xyz, [3, 50], axis=0), atol=1e-6)
    xyz[:] = np.nan
    hopeless = write_open3d_cloud(tmp_path / f"hopeless{suffix}", xyz, rgb)
    code, err = run_cli(capsys, "fit", hopeless, "-o", tmp_path / "m.npz")
    assert code == 1 and "every point holds NaN or Inf" in err, err
    assert not (tmp_path / "m.npz").exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["binary.ply", "ascii.pcd"])
def test_cli_refuses_a_truncated_cloud_before_the_fit_and_writes_nothing(
    whole_clouds, tmp_path, capsys, no_work, name
):
    source = whole_clouds[name]
    damaged = cut(source, tmp_path / name, source.stat().st_size // 2)
    before = listing(tmp_path)
    code, err = run_cli(
        capsys, "fit", damaged, "-o", tmp_path / "m.npz", "--png", tmp_path / "m.png"
    )
    assert code == 1 and "is truncated" in err and name in err, err
    code, err = run_cli(capsys, "calibrate", damaged, source, "-o", tmp_path / "out")
    assert code == 1 and "is truncated" in err, err
    code, err = run_cli(capsys, "register", source, damaged)
    assert code == 1 and "is truncated" in err, err
    assert listing(tmp_path) == before


def write_view(folder, images, depth_name="depth.png", color_name="color.png"):
    folder.mkdir()
    source = images["folder"]
    (folder / "depth.png").write_bytes((source / depth_name).read_bytes())
    (folder / "color.png").write_bytes((source / color_name).read_bytes())
    return folder


@pytest.mark.parametrize("which", ["depth", "color"])
def test_cli_refuses_a_truncated_rgbd_view_and_writes_nothing(
    images, tmp_path, capsys, no_work, which
):
    good = write_view(tmp_path / "good", images)
    bad = write_view(tmp_path / "bad", images)
    data = (bad / f"{which}.png").read_bytes()
    (bad / f"{which}.png").write_bytes(data[: int(len(data) * 0.6)])
    before = listing(tmp_path)
    intrinsics = "50,50,32,24"
    code, err = run_cli(
        capsys, "calibrate", good, bad, "--rgbd", "--intrinsics", intrinsics, "-o", tmp_path / "out"
    )
    assert code == 1 and "is truncated" in err and f"{which}.png" in err, err
    assert listing(tmp_path) == before


def test_cli_refuses_bad_intrinsics_and_gravity_before_any_work(images, tmp_path, capsys, no_work):
    views = [write_view(tmp_path / f"view{c}", images) for c in range(2)]
    bad = tmp_path / "intrinsics.txt"
    bad.write_text(INTRINSICS[:-8])
    before = listing(tmp_path)
    out = tmp_path / "out"
    code, err = run_cli(capsys, "calibrate", *views, "--rgbd", "--intrinsics", bad, "-o", out)
    assert code == 1 and "intrinsics.txt" in err, err
    code, err = run_cli(
        capsys, "calibrate", *views, "--rgbd", "--intrinsics", "nan,1,1,1", "-o", out
    )
    assert code == 1 and "finite" in err, err
    gravity = tmp_path / "gravity.txt"
    gravity.write_text("0 0\n")
    clouds = [write_open3d_cloud(tmp_path / f"c{c}.ply", *cloud_points(seed=c)) for c in range(2)]
    before = listing(tmp_path)
    code, err = run_cli(capsys, "calibrate", *clouds, "--gravity", gravity, "-o", out)
    assert code == 1 and "gravity.txt" in err, err
    assert listing(tmp_path) == before


def test_cli_refuses_a_broken_map_before_fitting_the_other_input(
    whole_clouds, tmp_path, capsys, no_work
):
    whole = save_map(tmp_path / "map.npz", small_state())
    damaged = cut(whole, tmp_path / "cut.npz", whole.stat().st_size // 2)
    before = listing(tmp_path)
    code, err = run_cli(capsys, "register", whole_clouds["binary.ply"], damaged)
    assert code == 1 and "cut.npz" in err and "fit ran" not in err, err
    assert listing(tmp_path) == before


# --- outputs: never an input nor another output, never in a read-only place ----------------


def test_an_output_that_is_an_input_or_another_output_is_refused_before_any_work(
    room, tmp_path, capsys, no_work
):
    cloud = tmp_path / "in.ply"
    cloud.write_bytes(room.read_bytes())
    link = tmp_path / "link.ply"
    link.symlink_to(cloud)
    hard = tmp_path / "hard.ply"
    os.link(cloud, hard)
    before = cloud.read_bytes()
    m = tmp_path / "m.npz"
    for option, path in [("--ply", cloud), ("--segments", cloud), ("--ply", link), ("--ply", hard)]:
        code, _, stderr = run(capsys, "fit", cloud, "-o", m, option, path, "--force")
        assert code == 1 and "would destroy an input" in stderr and option in stderr, stderr
    code, _, stderr = run(capsys, "fit", cloud, "-o", m, "--ply", tmp_path / "x.ply",
                          "--segments", tmp_path / "x.ply", "--force")  # fmt: skip
    assert code == 1 and "are the same file" in stderr, stderr
    code, _, stderr = run(capsys, "fit", cloud, "-o", m, "--init", m, "--force")
    assert code == 1 and "would destroy an input" in stderr, stderr
    # calibrate: a view inside -o under a name calibrate writes
    out = tmp_path / "out"
    out.mkdir()
    view = out / "merged_cloud.ply"
    view.write_bytes(before)
    code, _, stderr = run(capsys, "calibrate", view, cloud, "-o", out, "--force")
    assert code == 1 and "would destroy an input" in stderr and "-o" in stderr, stderr
    assert cloud.read_bytes() == before and view.read_bytes() == before
    assert files(tmp_path) == ["hard.ply", "in.ply", "link.ply", "out"]


def test_calibrate_into_a_read_only_folder_is_refused_before_any_work(
    tmp_path, capsys, no_work, room
):
    folder = tmp_path / "ro"
    mounted = _mount_tmpfs(folder, "ro,size=64k")
    if not mounted:
        if os.geteuid() == 0:
            pytest.skip("root writes through permissions and no read-only tmpfs could be mounted")
        folder.chmod(0o555)
    try:
        for out in (folder / "out", folder):
            code, _, stderr = run(capsys, "calibrate", room, room, "-o", out)
            assert code == 1 and f"cannot write into {folder}" in stderr, stderr
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(folder)], check=False)
        else:
            folder.chmod(0o755)
