"""jaxgng.cli: the parser and every command's argument errors, and ``python -m jaxgng``."""

import os
import subprocess
import sys

import pytest

from tests.helpers import run


@pytest.mark.parametrize(
    "argv, code, message",
    [
        ([], 2, "required"),
        (["explode"], 2, "invalid choice"),
        (["fit", "missing.ply", "-o", "m.npz"], 1, "does not exist"),
        (["fit", "{cloud}", "-o", "m.txt"], 1, "ends in .npz"),
        (["fit", "{cloud}", "-o", "{existing}"], 1, "exists; pass --force"),
        (["fit", "{cloud}", "-o", "m.npz", "--seed", "-3"], 2, "seeds are >= 0"),
        (["fit", "{cloud}", "-o", "m.npz", "--seed", "9223372036854775808"], 2, "<= 4294967295"),
        (["fit", "{cloud}", "-o", "m.npz", "--seed", "4294967296"], 2, "<= 4294967295"),
        (["fit", "{cloud}", "-o", "m.npz", "--max-nodes", "lots"], 2, "whole number"),
        (["fit", "{garbage}", "-o", "m.npz"], 1, "cannot read cloud"),
        (["fit", "{folder}", "-o", "m.npz"], 1, "is a folder"),
        (["register", "{existing}", "{cloud}"], 1, "cannot read map"),
        (["calibrate", "{cloud}", "-o", "out"], 1, "at least two"),
        (["calibrate", "{folder}", "{folder}", "-o", "out", "--rgbd"], 1, "--intrinsics"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "{existing}"], 1, "is a file"),
        (["demo", "--cameras", "0"], 2, "positive"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference", "2"], 1, "only 2 views"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference", "big"], 2, "'largest'"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--workers", "0"], 2, "positive"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--export", "ros"], 2, "ros: give a"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--units", "km"], 2, "invalid choice"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--frame-prefix", "a b"], 2, "frame"),
        (["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference-frame", "/a"], 2, "frame"),
        (
            ["calibrate", "{cloud}", "{cloud}", "-o", "out", "--reference-frame", "c_1"],
            1,
            "is the frame of camera 1",
        ),
        (["demo", "-o", "out", "--world", "sky"], 2, "invalid choice"),
        (["demo", "-o", "out", "--export", "urdf,kalibr,x"], 2, "unknown export format(s) x"),
    ],
)
def test_user_mistakes_get_a_message_and_an_exit_code(tmp_path, capsys, argv, code, message):
    files = {
        "cloud": tmp_path / "c.ply",
        "existing": tmp_path / "old.npz",
        "garbage": tmp_path / "bad.ply",
        "folder": tmp_path / "dir",
    }
    files["cloud"].write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
        "property float y\nproperty float z\nend_header\n0 0 0\n"
    )
    files["existing"].write_bytes(b"not a map")
    files["garbage"].write_bytes(b"\x00\x01 nothing")
    files["folder"].mkdir()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        got, out, err = run(capsys, *[a.format(**files) for a in argv])
    finally:
        os.chdir(cwd)
    assert got == code, err
    assert message in err
    assert files["existing"].read_bytes() == b"not a map"
    assert not (tmp_path / "m.npz").exists() and not (tmp_path / "out").exists()


def test_python_dash_m_jaxgng_runs_as_a_program(tmp_path):
    ok = subprocess.run(
        [sys.executable, "-m", "jaxgng", "--help"], capture_output=True, text=True, timeout=120
    )
    assert ok.returncode == 0 and "calibrate" in ok.stdout
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxgng",
            "fit",
            str(tmp_path / "no.ply"),
            "-o",
            str(tmp_path / "m.npz"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 1
    assert "does not exist" in bad.stderr and "Traceback" not in bad.stderr
