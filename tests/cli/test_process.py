"""jaxgng.cli.process: Ctrl-C stops a real ``jaxgng`` process with 130 whenever it comes and
writes nothing; warnings are one line."""

import contextlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxgng.io import write_cloud
from tests.helpers import files, run, truth_result

JAXGNG = Path(sys.executable).with_name("jaxgng")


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
