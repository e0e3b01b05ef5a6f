"""Outputs that are whole or absent (issue 31): a full disk, an output that is an input, a failed
or interrupted command, Ctrl-C at any moment, a read-only -o, the README's snippets.

Full disks are real: a 64 KiB tmpfs where the test may mount one (root), else a writer that
cuts its file short as Open3D's does and still reports success. Signals go to real ``jaxgng``
processes.
"""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_cli import truth_result

from jaxgng.cli import main
from jaxgng.io import export_graph_ply, read_cloud, save_map, write_cloud, write_json
from jaxgng.io.atomic import OutputSet, WriteFailed, _write_atomically

ROOT = Path(__file__).resolve().parents[1]
JAXGNG = Path(sys.executable).with_name("jaxgng")


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


def files(folder):
    """Every name in ``folder``, hidden temporaries included."""
    return sorted(p.name for p in Path(folder).iterdir())


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from jaxgng.scenes.synthetic import room_cloud

    folder = tmp_path_factory.mktemp("room")
    return write_cloud(folder / "room.ply", room_cloud(5000, seed=1))


def _mount_tmpfs(folder: Path, options: str) -> bool:
    folder.mkdir(exist_ok=True)
    if os.geteuid() != 0:
        return False
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True
    )
    return done.returncode == 0


@pytest.fixture
def full_disk(tmp_path, monkeypatch):
    """A folder on a 64 KiB file system, or (where mounting is refused) one whose Open3D
    writes are cut at 64 KiB and still return True, as Open3D's do on a full disk."""
    folder = tmp_path / "full"
    if _mount_tmpfs(folder, "size=64k"):
        yield folder
        subprocess.run(["umount", "-l", str(folder)], check=False)
        return
    from jaxgng._util.open3d import open3d

    o3d = open3d()
    real = o3d.io.write_point_cloud

    class CutIO:
        def __getattr__(self, name):
            return getattr(o3d.io, name)

        @staticmethod
        def write_point_cloud(path, cloud, *args, **kwargs):
            real(path, cloud, *args, **kwargs)
            if Path(path).parent == folder:
                with open(path, "r+b") as handle:
                    handle.truncate(64 * 1024)
            return True

    monkeypatch.setattr(o3d, "io", CutIO())
    yield folder


# --- 1. every written file is checked before its rename ---------------------------------------


@pytest.mark.parametrize("suffix", [".pcd", ".ply", ".xyz"])
def test_a_cloud_cut_short_on_a_full_disk_is_refused_and_leaves_nothing(full_disk, suffix):
    cloud = np.random.default_rng(0).uniform(0, 1, (20_000, 6)).astype(np.float32)
    good = write_cloud(full_disk / f"good{suffix}", cloud[:100])
    before = good.read_bytes()
    with pytest.raises(OSError, match="failed, so it was not written") as caught:
        write_cloud(full_disk / f"seg{suffix}", cloud)
    assert "no space left" in str(caught.value) or "truncated" in str(caught.value)
    with pytest.raises(OSError, match="not written"):  # --force over a good file keeps it
        write_cloud(good, cloud, overwrite=True)
    assert good.read_bytes() == before and files(full_disk) == [good.name]
    np.testing.assert_allclose(read_cloud(good)[:, :3], cloud[:100, :3], atol=1e-5)


@pytest.mark.parametrize(
    "suffix, content",
    [
        (".npz", lambda: _npz_bytes()[:-40]),
        (".png", lambda: _png_bytes()[:-20]),
        (".json", lambda: b'{"cameras": [1, 2'),
        (".ply", lambda: b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"),
        (".yaml", lambda: b""),
    ],
)
def test_every_kind_of_output_cut_short_by_its_writer_is_refused(tmp_path, suffix, content):
    """A writer that returns without an error but leaves a cut file (maps, pictures, JSON,
    graphs, exports): the check after writing refuses it, nothing is left under the name."""
    path = tmp_path / f"out{suffix}"
    with pytest.raises(WriteFailed, match=f"writing {re.escape(str(path))} failed"):
        _write_atomically(path, lambda temporary: temporary.write_bytes(content()), True)
    assert files(tmp_path) == []


def _npz_bytes():
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, a=np.arange(1000))
    return buffer.getvalue()


def _png_bytes():
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure = plt.figure(figsize=(1, 1))
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    return buffer.getvalue()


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


# --- 4. an output is never an input, nor another output ---------------------------------------


@pytest.fixture
def no_work(monkeypatch):
    import jaxgng
    import jaxgng.calibration.build

    def must_not_run(*args, **kwargs):
        raise AssertionError("the work ran although the outputs were refused")

    monkeypatch.setattr(jaxgng, "fit", must_not_run)
    monkeypatch.setattr(jaxgng.calibration.build, "build_map", must_not_run)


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


# --- 5. a command's outputs are one unit ------------------------------------------------------


def test_an_output_set_moves_all_or_none(tmp_path):
    old = save_map(tmp_path / "m.npz", (np.zeros((3, 3), np.float32), np.zeros((0, 2), np.int32)))
    before = old.read_bytes()
    nodes, edges = np.eye(3, dtype=np.float32), np.array([[0, 1]], np.int32)
    with pytest.raises(RuntimeError, match="the picture failed"), OutputSet():
        save_map(old, (nodes, edges), overwrite=True)
        export_graph_ply(tmp_path / "m.ply", nodes, edges)
        raise RuntimeError("the picture failed")
    assert old.read_bytes() == before and files(tmp_path) == ["m.npz"]
    with OutputSet() as unit:
        unit.remove(tmp_path / "stale.png")
        (tmp_path / "stale.png").write_bytes(b"x")
        save_map(old, (nodes, edges), overwrite=True)
        export_graph_ply(tmp_path / "m.ply", nodes, edges)
        assert files(tmp_path)[:2] != ["m.npz", "m.ply"] and not (tmp_path / "m.ply").exists()
    assert files(tmp_path) == ["m.npz", "m.ply"] and old.read_bytes() != before


def _calibrate_on_truth(monkeypatch, tmp_path):
    import jaxgng.calibration.build
    from jaxgng.scenes.synthetic import demo_scene

    scene = demo_scene(n_cameras=2, seed=0)
    poses = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    views = [write_cloud(tmp_path / f"v{c}.ply", cloud) for c, cloud in enumerate(scene["clouds"])]
    monkeypatch.setattr(
        jaxgng.calibration.build, "build_map", lambda clouds, **kwargs: truth_result(clouds, poses)
    )
    return views


def test_calibrate_force_leaves_one_consistent_run_and_an_interrupt_leaves_the_last(
    tmp_path, capsys, monkeypatch
):
    import jaxgng.viz.render

    views = _calibrate_on_truth(monkeypatch, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # a user's file: never touched
    code, _, stderr = run(capsys, "calibrate", *views, "-o", out)
    assert code == 0, stderr
    first = {name: (out / name).read_bytes() for name in files(out)}
    assert "calibration.png" in first and "cameras.urdf" in first
    listed = json.loads(first["extrinsics.json"])["outputs"]
    assert sorted(listed) == sorted(set(first) - {"notes.txt"})

    # Ctrl-C while the pictures are drawn: the first run stays as it was, whole
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(jaxgng.viz.render, "render_calibration", interrupted)
        code, _, stderr = run(capsys, "calibrate", *views, "-o", out, "--force", "--seed", "1")
    assert code == 130 and stderr.strip().endswith("interrupted"), stderr
    assert {name: (out / name).read_bytes() for name in files(out)} == first

    # --force without pictures and with one export: no picture or export of the first run stays
    code, _, stderr = run(
        capsys, "calibrate", *views, "-o", out, "--force", "--no-png", "--export", "urdf"
    )
    assert code == 0, stderr
    assert files(out) == sorted(
        ["cameras.urdf", "extrinsics.json", "merged_cloud.ply", "merged_map.npz",
         "merged_map.ply", "notes.txt"]
    )  # fmt: skip
    assert (out / "notes.txt").read_text() == "mine"


def test_calibrate_into_a_new_folder_that_fails_leaves_no_folder(tmp_path, capsys, monkeypatch):
    import jaxgng.viz.render

    views = _calibrate_on_truth(monkeypatch, tmp_path)

    def broken(*args, **kwargs):
        raise OSError("the picture could not be drawn")

    monkeypatch.setattr(jaxgng.viz.render, "render_map", broken)
    code, _, stderr = run(capsys, "calibrate", *views, "-o", tmp_path / "new")
    assert code == 1 and "could not be drawn" in stderr
    assert not (tmp_path / "new").exists()


# --- 8. calibrate -o into a read-only place is refused before any work -------------------------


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


# --- 6. Ctrl-C stops a real jaxgng process, whenever it comes ---------------------------------


def _fit_and_interrupt(room, out: Path, when):
    out.mkdir()
    argv = [str(JAXGNG), "fit", str(room), "-o", str(out / "m.npz"), "--max-nodes", "150"]
    argv += ["--ply", str(out / "m.ply"), "--segments", str(out / "s.ply")]
    argv += ["--png", str(out / "m.png")]
    # a user's terminal delivers SIGINT; a test run started in the background (``&``, nohup)
    # ignores it, and jaxgng rightly keeps an ignored SIGINT ignored: give the child the default
    process = subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    start = time.monotonic()
    if when == "writing":  # the first output's temporary file exists: the write phase began
        # (not the folder's write test, made and deleted at the start, itself held from Ctrl-C)
        def writing():
            return any(not p.name.startswith(".jaxgng-write-test.") for p in out.iterdir())

        while not writing() and process.poll() is None:
            time.sleep(0.002)
    else:
        time.sleep(max(0.0, when - (time.monotonic() - start)))
    process.send_signal(signal.SIGINT)
    try:
        stdout, stderr = process.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            process.kill()
    return process.returncode, stdout, stderr


@pytest.mark.xdist_group("room_fit_150")
@pytest.mark.parametrize("when", [0.2, 0.3, 0.9, "writing"])
def test_ctrl_c_stops_jaxgng_with_130_and_writes_nothing(room, tmp_path, when):
    code, stdout, stderr = _fit_and_interrupt(room, tmp_path / "out", when)
    assert code == 130, (code, stdout, stderr)
    assert stderr.strip().splitlines() == [stderr.strip()] and stderr.strip().endswith(
        "interrupted"
    ), stderr
    assert "Exception ignored" not in stderr and "wrote" not in stdout
    assert files(tmp_path / "out") == []


# --- 9. the README's Python snippets run as written -------------------------------------------


def _readme_python_blocks():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^( *)```python\n(.*?)^\1```", text, flags=re.S | re.M)
    return [re.sub(rf"^{indent}", "", body, flags=re.M) for indent, body in blocks]


def _run_snippet(code: str, cwd: Path, timeout: int = 300):
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_import_jaxgng_then_open3d_works_as_the_readme_says(tmp_path):
    done = _run_snippet("import jaxgng, open3d; print(open3d.__version__)", tmp_path)
    assert done.returncode == 0, done.stderr
    done = _run_snippet("import jaxgng, sys; print('open3d' in sys.modules)", tmp_path)
    assert done.stdout.strip() == "False", done.stderr  # import jaxgng still loads no Open3D


# Open3D's viewer blocks (or waits for a display): once the snippet has imported Open3D itself,
# its draw_geometries is replaced by one that lists what it was given
NO_VIEWER = """
import builtins, sys
_import = builtins.__import__
def _patched(name, *args, **kwargs):
    module = _import(name, *args, **kwargs)
    o3d = sys.modules.get("open3d")
    view = getattr(o3d, "visualization", None)
    if getattr(view, "draw_geometries", None) is not None and not hasattr(view, "_drawn"):
        view._drawn = []
        view.draw_geometries = lambda geometries, *a, **k: print(
            "drawn", *sorted(type(g).__name__ for g in geometries))
    return module
builtins.__import__ = _patched
"""


def test_the_readmes_open3d_snippet_runs(tmp_path, room):
    (snippet,) = [block for block in _readme_python_blocks() if "room.ply" in block]
    assert snippet.index("import jaxgng") < snippet.index("import open3d")
    (tmp_path / "room.ply").write_bytes(room.read_bytes())
    done = _run_snippet(NO_VIEWER + snippet, tmp_path, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["drawn", "LineSet", "PointCloud"], done.stdout


def test_the_readmes_python_api_snippet_runs_and_places_every_camera(tmp_path):
    (snippet,) = [block for block in _readme_python_blocks() if "demo_scene(" in block]
    done = _run_snippet(snippet, tmp_path, timeout=400)
    assert done.returncode == 0, done.stderr[-2000:]
    first, last = done.stdout.strip().splitlines()[-2:]
    nodes, error = first.split()
    assert int(nodes) > 1000 and 0.0 < float(error) < 0.05, first
    # the registration of camera 1 onto camera 0 succeeds, and every camera is placed
    assert last == "True [True, True, True]", done.stdout


# --- the small ones ---------------------------------------------------------------------------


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


def test_warnings_are_one_line_and_a_lonely_reference_suggests_largest(
    tmp_path, capsys, monkeypatch
):
    import warnings

    import jaxgng.calibration.build
    from jaxgng.scenes.synthetic import room_cloud

    views = [write_cloud(tmp_path / f"v{c}.ply", room_cloud(3000, seed=c)) for c in range(3)]

    def lonely(clouds, **kwargs):
        warnings.warn("a note\n  over two lines", UserWarning, stacklevel=1)
        return truth_result(clouds, [np.eye(4), None, None])

    monkeypatch.setattr(jaxgng.calibration.build, "build_map", lonely)
    out = tmp_path / "out"
    code, _, stderr = run(capsys, "calibrate", *views, "-o", out, "--no-png", "--reference", "0")
    assert code == 3, stderr
    assert "jaxgng: warning: a note over two lines\n" in stderr
    assert "UserWarning" not in stderr and ".py:" not in stderr
    assert "leave --reference out (largest)" in stderr, stderr


def test_an_output_that_is_a_symbolic_link_is_written_through_to_its_target(tmp_path):
    target = write_json(tmp_path / "real.json", {"run": 1})
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_json(link, {"run": 2}, overwrite=True)
    assert link.is_symlink() and json.loads(target.read_text()) == {"run": 2}
    assert files(tmp_path) == ["link.json", "real.json"]
