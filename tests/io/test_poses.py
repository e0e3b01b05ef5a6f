"""jaxgng.io.poses: poses, ground-truth logs, gravity and the slambook quaternions, and
text files (poses, logs, gravity, intrinsics) cut, emptied, foreign or holding NaN."""

import numpy as np
import pytest

from jaxgng.io import Intrinsics, read_gravity, read_gt_log, read_pose, read_slambook_poses
from tests.helpers import INTRINSICS, png_bytes


def test_poses_and_logs(tmp_path, data_dir):
    kitchen = data_dir / "7scenes_redkitchen"
    pairs = read_gt_log(kitchen / "pairs_gt.log")
    assert [(a, b) for a, b, _ in pairs] == [
        (300, 999),
        (0, 100),
        (0, 300),
        (850, 950),
        (350, 900),
        (450, 850),
    ]
    for a, b, transform in pairs:
        # the README's relative GT: T_a->b = inv(P_b) P_a
        pose_a = read_pose(kitchen / "frames" / f"frame-{a:06d}.pose.txt")
        pose_b = read_pose(kitchen / "frames" / f"frame-{b:06d}.pose.txt")
        assert pose_a.dtype == np.float64 and pose_a.shape == (4, 4)
        np.testing.assert_allclose(transform, np.linalg.inv(pose_b) @ pose_a, atol=1e-6)
    ((a, b, fragments),) = read_gt_log(data_dir / "sun3d_studyroom" / "fragments_gt.log")
    assert (a, b) == (1, 2) and fragments[0, 3] == pytest.approx(-2.829179724)

    bad = tmp_path / "bad.pose.txt"
    bad.write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    with pytest.raises(ValueError, match="4x4"):
        read_pose(bad)
    bad.write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(ValueError, match="rotation"):
        read_pose(bad)
    bad.write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n")
    with pytest.raises(ValueError, match="0 0 0 1"):
        read_pose(bad)
    bad.write_text("1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n")
    with pytest.raises(ValueError, match="NaN"):
        read_pose(bad)
    with pytest.raises(FileNotFoundError, match="pose"):
        read_pose(tmp_path / "missing.pose.txt")
    log = tmp_path / "bad.log"
    log.write_text("0 1 2\n1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    with pytest.raises(ValueError, match="blocks of 5"):
        read_gt_log(log)
    log.write_text("0 1 2\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n")
    with pytest.raises(ValueError, match="block 1"):
        read_gt_log(log)
    slam = tmp_path / "pose.txt"
    slam.write_text("0 0 0 0 0 0 1\n1 2 3 0 0 0 2\n")
    with pytest.raises(ValueError, match="line 2.*norm"):
        read_slambook_poses(slam)
    slam.write_text("0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match="7 numbers"):
        read_slambook_poses(slam)


def test_gravity(tmp_path, data_dir):
    kitchen = data_dir / "7scenes_redkitchen"
    gravity = read_gravity(kitchen / "gravity-direction.txt")
    assert gravity.shape == (3,) and np.linalg.norm(gravity) == pytest.approx(1)
    np.testing.assert_allclose(gravity, [-0.008875, 0.904426, 0.426539], atol=1e-5)
    # in the first frame's camera (y down), gravity points mostly along +y
    pose = read_pose(kitchen / "frames" / "frame-000000.pose.txt")
    assert (pose[:3, :3].T @ gravity)[1] > 0.7
    bad = tmp_path / "gravity.txt"
    bad.write_text("0 0\n")
    with pytest.raises(ValueError, match="3 finite numbers"):
        read_gravity(bad)
    bad.write_text("0 0 0\n")
    with pytest.raises(ValueError, match="zero"):
        read_gravity(bad)


def test_slambook_quaternion_order():
    """(qx, qy, qz, qw) = (0, 0, sin 45, cos 45) turns x onto y (a 90 degree turn about z)."""
    from jaxgng.io import quaternion_to_rotation

    s = np.sqrt(0.5)
    np.testing.assert_allclose(
        quaternion_to_rotation([0, 0, s, s]) @ [1, 0, 0], [0, 1, 0], atol=1e-12
    )


# --- damaged text files (the fault suite) ---------------------------------------------------


POSE = "1 0 0 0.5\n0 1 0 -0.25\n0 0 1 2\n0 0 0 1\n"


SLAMBOOK = "-0.228993 0.00645704 0.0287837 -0.0004327 -0.113131 -0.0326832 0.993042\n" * 2


GT_LOG = "0 1 2\n" + POSE


GRAVITY = "0.01 0.99 -0.02\n"


TEXT_READERS = {
    "intrinsics": (INTRINSICS, Intrinsics.from_file),
    "pose": (POSE, read_pose),
    "slambook": (SLAMBOOK, read_slambook_poses),
    "gt_log": (GT_LOG, read_gt_log),
    "gravity": (GRAVITY, read_gravity),
}


@pytest.mark.parametrize("kind", TEXT_READERS)
def test_text_files_cut_empty_foreign_and_nan_are_refused(tmp_path, kind):
    text, reader = TEXT_READERS[kind]
    whole = tmp_path / f"{kind}.txt"
    whole.write_text(text)
    reader(whole)  # the whole file reads
    # cut inside a number of the last line, and after its first number
    last_line = text.rstrip("\n").rfind("\n") + 1
    first_gap = text[last_line:].index(" ")
    for length in (last_line + 1, last_line + first_gap + 1):
        damaged = tmp_path / f"cut-{kind}-{length}.txt"
        damaged.write_text(text[:length])
        with pytest.raises(ValueError, match=f"cut-{kind}"):
            reader(damaged)
    empty = tmp_path / f"empty-{kind}.txt"
    empty.write_text("\n")
    with pytest.raises(ValueError, match=f"empty-{kind}"):
        reader(empty)
    foreign = tmp_path / f"picture-{kind}.txt"
    foreign.write_bytes(png_bytes(np.zeros((4, 4, 3), np.uint8)))
    with pytest.raises(ValueError, match=f"picture-{kind}"):
        reader(foreign)
    for bad in ("nan", "inf", "-inf"):
        poisoned = tmp_path / f"{bad}-{kind}.txt"
        poisoned.write_text(text[:last_line] + bad + text[last_line + first_gap :])
        with pytest.raises(ValueError, match=f"{bad}-{kind}"):
            reader(poisoned)
