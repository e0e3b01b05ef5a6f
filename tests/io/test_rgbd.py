"""jaxgng.io.rgbd: back-projection, intrinsics, the shared data's frames and images, and
colour / depth images damaged the ways files get damaged."""

import struct

import numpy as np
import pytest

from jaxgng.io import (
    SLAMBOOK_INTRINSICS,
    Intrinsics,
    read_cloud,
    read_color,
    read_depth,
    read_rgbd_frame,
    read_slambook_poses,
    rgbd_to_cloud,
)
from tests.helpers import cut

K = Intrinsics(fx=500.0, fy=400.0, cx=2.0, cy=1.5, width=5, height=4)


def small_frame():
    depth = np.zeros((4, 5), np.uint16)
    depth[1, 3] = 2500  # row 1, column 3, 2.5 m
    depth[3, 0] = 800
    depth[2, 2] = 6000
    color = np.zeros((4, 5, 3), np.float32)
    color[1, 3] = (0.1, 0.2, 0.3)
    color[3, 0] = (1.0, 0.5, 0.0)
    color[2, 2] = (0.0, 0.0, 1.0)
    return color, depth


def test_rgbd_to_cloud_matches_hand_computed_pixels():
    color, depth = small_frame()
    cloud = rgbd_to_cloud(color, depth, K)
    assert cloud.dtype == np.float32 and cloud.shape == (3, 6)
    # row-major order: (1, 3), (2, 2), (3, 0); x = (u - cx) z / fx, y = (v - cy) z / fy
    np.testing.assert_allclose(
        cloud,
        [
            [(3 - 2.0) * 2.5 / 500, (1 - 1.5) * 2.5 / 400, 2.5, 0.1, 0.2, 0.3],
            [0.0, (2 - 1.5) * 6.0 / 400, 6.0, 0.0, 0.0, 1.0],
            [(0 - 2.0) * 0.8 / 500, (3 - 1.5) * 0.8 / 400, 0.8, 1.0, 0.5, 0.0],
        ],
        rtol=1e-6,
    )


def test_rgbd_to_cloud_cuts_scale_stride_and_no_colour():
    color, depth = small_frame()
    near = rgbd_to_cloud(None, depth, K, depth_max=3.0)
    assert near.shape == (2, 3)
    np.testing.assert_allclose(near[:, 2], [2.5, 0.8])
    far = rgbd_to_cloud(color, depth, K, depth_min=1.0)
    np.testing.assert_allclose(far[:, 2], [2.5, 6.0])
    scaled = rgbd_to_cloud(None, depth, K, depth_scale=5000.0)
    np.testing.assert_allclose(scaled[:, 2], [0.5, 1.2, 0.16], rtol=1e-6)
    # stride 2 keeps rows 0, 2 and columns 0, 2, 4: only pixel (2, 2), at its full-image position
    strided = rgbd_to_cloud(color, depth, K, stride=2)
    np.testing.assert_allclose(strided, [[0.0, 0.5 * 6.0 / 400, 6.0, 0, 0, 1]], rtol=1e-6)
    assert rgbd_to_cloud(color, np.zeros_like(depth), K).shape == (0, 6)
    # 65535, the saturated value, marks missing depth as 0 does (7-Scenes, Kinect SDK)
    saturated = depth.copy()
    saturated[0, 0] = saturated[2, 2] = 65535
    np.testing.assert_allclose(rgbd_to_cloud(None, saturated, K)[:, 2], [2.5, 0.8])
    as_bytes = rgbd_to_cloud((color * 255).round().astype(np.uint8), depth, K)
    np.testing.assert_allclose(as_bytes, rgbd_to_cloud(color, depth, K), atol=1 / 255)


@pytest.mark.parametrize(
    "change, error, match",
    [
        (dict(depth=np.zeros((4, 5), np.float32)), TypeError, "uint16"),
        (dict(depth=np.zeros((4, 5), np.int32)), TypeError, "uint16"),
        (dict(depth=np.zeros((4, 5, 1), np.uint16)), ValueError, r"\[H, W\]"),
        (dict(depth=np.zeros((6, 5), np.uint16)), ValueError, "intrinsics are for 5x4"),
        (dict(color=np.zeros((4, 5), np.float32)), ValueError, r"\[H, W, 3\]"),
        (dict(color=np.full((4, 5, 3), 2.0, np.float32)), ValueError, r"\[0, 1\]"),
        (dict(color=np.full((4, 5, 3), np.nan, np.float32)), ValueError, "finite"),
        (dict(intrinsics=(500, 500, 2, 1.5)), TypeError, "Intrinsics"),
        (dict(depth_scale=0.0), ValueError, "depth_scale"),
        (dict(depth_scale=float("nan")), ValueError, "depth_scale"),
        (dict(depth_min=-1.0), ValueError, "depth_min"),
        (dict(depth_max=0.0), ValueError, "depth_max"),
        (dict(stride=0), ValueError, "stride"),
        (dict(stride=1.5), ValueError, "stride"),
    ],
)
def test_rgbd_to_cloud_rejects_bad_input(change, error, match):
    color, depth = small_frame()
    arguments = dict(color=color, depth=depth, intrinsics=K) | change
    with pytest.raises(error, match=match):
        rgbd_to_cloud(**arguments)


@pytest.mark.parametrize(
    "arguments, match",
    [
        (dict(fx=0.0, fy=1.0, cx=0.0, cy=0.0), "positive"),
        (dict(fx=-500.0, fy=500.0, cx=0.0, cy=0.0), "positive"),
        (dict(fx=float("inf"), fy=1.0, cx=0.0, cy=0.0), "finite"),
        (dict(fx=1.0, fy=1.0, cx=float("nan"), cy=0.0), "finite"),
        (dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=0), "width"),
        (dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, height=480.5), "height"),
    ],
)
def test_intrinsics_reject_nonsense(arguments, match):
    with pytest.raises(ValueError, match=match):
        Intrinsics(**arguments)
    with pytest.raises(TypeError, match="number"):
        Intrinsics("585", 585, 320, 240)


def test_intrinsics_from_file(tmp_path, data_dir):
    kitchen = Intrinsics.from_file(data_dir / "7scenes_redkitchen" / "camera-intrinsics.txt")
    assert (kitchen.fx, kitchen.fy, kitchen.cx, kitchen.cy) == (585.0, 585.0, 320.0, 240.0)
    study = Intrinsics.from_file(data_dir / "sun3d_studyroom" / "camera-intrinsics.txt", 640, 480)
    assert study.fx == pytest.approx(570.342205) and (study.width, study.height) == (640, 480)
    np.testing.assert_array_equal(study.matrix, [[study.fx, 0, 320], [0, study.fy, 240], [0, 0, 1]])
    bad = tmp_path / "k.txt"
    bad.write_text("585 0 320\n0 585 240\n")
    with pytest.raises(ValueError, match="3x3"):
        Intrinsics.from_file(bad)
    bad.write_text("585 0 320\n0 585 240\n0 1 1\n")
    with pytest.raises(ValueError, match="pinhole"):
        Intrinsics.from_file(bad)
    bad.write_text("585 2 320\n0 585 240\n0 0 1\n")
    with pytest.raises(ValueError, match="skew"):
        Intrinsics.from_file(bad)
    bad.write_text("fx 0 320\n0 585 240\n0 0 1\n")
    with pytest.raises(ValueError, match="numbers"):
        Intrinsics.from_file(bad)
    with pytest.raises(FileNotFoundError, match="intrinsics"):
        Intrinsics.from_file(tmp_path / "missing.txt")


@pytest.mark.parametrize("frame, points", [("frame-000999", 293_525), ("frame-000850", 268_984)])
def test_real_7scenes_frame_matches_the_staged_cloud(data_dir, frame, points):
    # frame 850 marks 2225 pixels missing with 65535 instead of 0: as depths they would be
    # points 65 m away, which the staged cloud (depth at most 4 m) does not hold
    frames = data_dir / "7scenes_redkitchen" / "frames"
    cloud = read_rgbd_frame(
        frames / f"{frame}.color.jpg",
        frames / f"{frame}.depth.png",
        data_dir / "7scenes_redkitchen" / "camera-intrinsics.txt",
    )
    reference = read_cloud(data_dir / "clouds" / "7scenes_redkitchen" / f"{frame}.ply")
    assert cloud.dtype == np.float32 and cloud.shape == reference.shape == (points, 6)
    assert cloud[:, 2].max() < 4.0
    # the staged cloud was back-projected with the same pixel order; floats differ by an ulp
    np.testing.assert_allclose(cloud[:, :3], reference[:, :3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(cloud[:, 3:], reference[:, 3:], rtol=0, atol=1e-6)


def test_slambook_pgm_is_big_endian(data_dir):
    path = data_dir / "slambook_joinmap" / "depth" / "1.pgm"
    depth = read_depth(path)
    assert depth.dtype == np.uint16 and depth.shape == (480, 640)
    raw = path.read_bytes()
    header_end = raw.index(b"65535") + len(b"65535") + 1  # one whitespace after maxval
    samples = raw[header_end:]
    assert len(samples) == 480 * 640 * 2
    # a manual parse of a few valid pixels, most significant byte first
    rows, cols = np.nonzero(depth)
    for v, u in list(zip(rows, cols))[:: len(rows) // 7][:7]:
        offset = 2 * (v * 640 + u)
        (want,) = struct.unpack(">H", samples[offset : offset + 2])
        assert depth[v, u] == want == samples[offset] * 256 + samples[offset + 1]
    # millimetres up to 9.8 m, as the data README says; little-endian would read garbage
    assert 9000 < depth.max() < 10_000
    swapped = depth.byteswap()
    assert swapped[depth > 0].max() > 20_000


def test_slambook_views_back_project_and_overlap(data_dir):
    """Views 4 and 5 (overlap 0.53 at 2 cm per the README) meet under the slambook poses."""
    from jaxgng._util.open3d import open3d

    folder = data_dir / "slambook_joinmap"
    poses = read_slambook_poses(folder / "pose.txt")
    assert len(poses) == 5
    for pose in poses:
        np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-9)
    clouds = []
    for view in (4, 5):
        cloud = read_rgbd_frame(
            folder / "color" / f"{view}.png",
            folder / "depth" / f"{view}.pgm",
            SLAMBOOK_INTRINSICS,
            depth_max=7.0,
            stride=2,
        )
        pose = poses[view - 1]
        clouds.append(cloud[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3])
    o3d = open3d()

    def overlap(points_a, points_b):
        a, b = (
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)) for p in (points_a, points_b)
        )
        return (np.asarray(a.compute_point_cloud_distance(b)) < 0.03).mean()

    assert overlap(*clouds) > 0.4
    # camera-to-world read as world-to-camera (or the quaternion order wrong) does not line up
    wrong = []
    for view, cloud in zip((4, 5), clouds):
        pose = poses[view - 1]
        local = (cloud - pose[:3, 3]) @ pose[:3, :3]  # back to the camera frame
        inverse = np.linalg.inv(pose)
        wrong.append(local @ inverse[:3, :3].T + inverse[:3, 3])
    assert overlap(*wrong) < 0.2


def test_image_readers_reject_bad_files(tmp_path, data_dir):
    with pytest.raises(FileNotFoundError, match="depth"):
        read_depth(tmp_path / "missing.png")
    with pytest.raises(FileNotFoundError, match="colour"):
        read_color(tmp_path / "missing.png")
    colour = data_dir / "7scenes_redkitchen" / "frames" / "frame-000000.color.jpg"
    image = read_color(colour)
    assert image.dtype == np.float32 and image.shape == (480, 640, 3)
    assert 0 <= image.min() and image.max() <= 1
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not a png at all")
    with pytest.raises(ValueError, match="not an image"):
        read_depth(broken)
    with pytest.raises(ValueError, match="unsupported depth format"):
        read_depth(colour)
    eight_bit = tmp_path / "grey.pgm"
    eight_bit.write_bytes(b"P5\n2 2\n255\n\x00\x01\x02\x03")
    with pytest.raises(ValueError, match="8-bit"):
        read_depth(eight_bit)
    truncated = tmp_path / "short.pgm"
    truncated.write_bytes(b"P5\n# comment\n2 2\n65535\n\x00\x01\x02")
    with pytest.raises(ValueError, match="truncated"):
        read_depth(truncated)
    tiny = tmp_path / "tiny.pgm"
    tiny.write_bytes(b"P5\n# a comment line\n2 1\n65535\n\x01\x02\xff\x00")
    np.testing.assert_array_equal(read_depth(tiny), [[0x0102, 0xFF00]])
    ascii_pgm = tmp_path / "ascii.pgm"
    ascii_pgm.write_bytes(b"P2\n2 1\n65535\n1 2\n")
    with pytest.raises(ValueError, match="P5"):
        read_depth(ascii_pgm)
    # an 8-bit PNG is not depth
    with pytest.raises(ValueError, match="16-bit"):
        read_depth(data_dir / "slambook_joinmap" / "color" / "1.png")
    # colour and depth of different sizes
    with pytest.raises(ValueError, match="resize"):
        read_rgbd_frame(colour, tiny, Intrinsics(500, 500, 1, 0.5))


# --- damaged images: colour PNG / JPEG, 16-bit depth PNG, PGM (the fault suite) -------------


def test_whole_images_read_back(images):
    folder = images["folder"]
    np.testing.assert_array_equal(read_depth(folder / "depth.png"), images["depth"])
    np.testing.assert_array_equal(read_depth(folder / "depth.pgm"), images["depth"])
    np.testing.assert_allclose(read_color(folder / "color.png"), images["colour"] / 255, atol=1e-6)
    jpeg = read_color(folder / "color.jpg")
    assert jpeg.shape == (48, 64, 3) and np.abs(jpeg - images["colour"] / 255).mean() < 0.02


@pytest.mark.parametrize("offset", [0.003, 0.1, 0.5, 0.9, -12, -1])
@pytest.mark.parametrize("name", ["depth.png", "color.png", "color.jpg", "depth.pgm"])
def test_truncated_image_is_refused_naming_the_file(images, tmp_path, name, offset):
    source = images["folder"] / name
    size = source.stat().st_size
    length = size + offset if offset < 0 else int(size * offset)
    damaged = cut(source, tmp_path / f"cut-{name}", length)
    reader = read_depth if name.startswith("depth") else read_color
    with pytest.raises(ValueError, match="cut-"):
        reader(damaged)


def test_damaged_png_inside_is_refused(images, tmp_path):
    data = bytearray((images["folder"] / "depth.png").read_bytes())
    data[60] ^= 0xFF  # a byte inside the compressed image data
    flipped = tmp_path / "flipped.png"
    flipped.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="damaged"):
        read_depth(flipped)


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".pgm"])
def test_empty_and_foreign_images_are_refused(images, tmp_path, suffix):
    empty = tmp_path / f"empty{suffix}"
    empty.write_bytes(b"")
    reader = read_depth if suffix == ".pgm" else read_color
    with pytest.raises(ValueError, match="is empty"):
        reader(empty)
    foreign = tmp_path / f"cloud{suffix}"
    foreign.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(ValueError, match="cloud"):
        reader(foreign)
    if suffix == ".png":  # colour is not depth
        with pytest.raises(ValueError, match="16-bit"):
            read_depth(images["folder"] / "color.png")
