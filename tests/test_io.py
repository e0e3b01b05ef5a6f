"""jaxgng.io: RGB-D back-projection, the shared data's formats, map files, graph exports."""

import dataclasses
import os
import struct

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgng.gng.state import GNGState
from jaxgng.io import (
    SLAMBOOK_INTRINSICS,
    Intrinsics,
    export_graph_ply,
    graph_to_lineset,
    load_map,
    read_cloud,
    read_color,
    read_depth,
    read_gravity,
    read_gt_log,
    read_pose,
    read_rgbd_frame,
    read_slambook_poses,
    rgbd_to_cloud,
    save_map,
    write_cloud,
    write_json,
)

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


# --------------------------------------------------------------------------------------------
# Back-projection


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


# --------------------------------------------------------------------------------------------
# The shared data's formats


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


# --------------------------------------------------------------------------------------------
# Map files


def random_state(seed=0, m=40, f=6):
    rng = np.random.default_rng(seed)
    active = rng.uniform(size=m) < 0.7
    upper = np.triu(rng.uniform(size=(m, m)) < 0.2, 1)
    edges = (upper | upper.T) & active[:, None] & active[None, :]
    weights = np.where(active[:, None], rng.normal(size=(m, f)), 0).astype(np.float32)
    if f == 6:
        weights[:, 3:] = np.where(active[:, None], rng.uniform(size=(m, 3)), 0)
    return GNGState(
        weights=jnp.asarray(weights),
        error=jnp.asarray(rng.uniform(size=m).astype(np.float32) * active),
        active=jnp.asarray(active),
        edges=jnp.asarray(edges),
        fresh=jnp.asarray(active & (rng.uniform(size=m) < 0.3)),
    )


@pytest.mark.parametrize("features", [3, 6])
def test_save_load_round_trip_is_bit_identical(tmp_path, features):
    state = random_state(features, f=features)
    meta = {"seed": np.int64(3), "config": {"max_nodes": 40}, "qe": np.float32(0.25)}
    path = save_map(tmp_path / "map.npz", state, meta=meta)
    assert path == tmp_path / "map.npz"
    loaded, loaded_meta = load_map(path, return_meta=True)
    for field in ("weights", "error", "active", "edges", "fresh"):
        want, got = np.asarray(getattr(state, field)), np.asarray(getattr(loaded, field))
        assert got.dtype == want.dtype and got.shape == want.shape
        assert got.tobytes() == want.tobytes(), field
    assert loaded_meta == {"seed": 3, "config": {"max_nodes": 40}, "qe": 0.25}
    assert isinstance(load_map(path), GNGState)
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask  # not the temporary file's 0600


def test_save_nodes_and_edges(tmp_path):
    from jaxgng.gng.state import export_graph

    nodes = np.random.default_rng(1).uniform(size=(5, 6)).astype(np.float32)
    edges = np.array([[0, 1], [3, 1], [2, 4]], np.int32)
    loaded = load_map(save_map(tmp_path / "graph.npz", (nodes, edges)))
    got_nodes, got_edges = export_graph(loaded)
    assert got_nodes.tobytes() == nodes.tobytes()
    np.testing.assert_array_equal(got_edges, [[0, 1], [1, 3], [2, 4]])


def test_save_refuses_to_overwrite(tmp_path):
    path = save_map(tmp_path / "map.npz", random_state(0))
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_map(path, random_state(1))
    assert path.read_bytes() == before
    save_map(path, random_state(1), overwrite=True)
    np.testing.assert_array_equal(load_map(path).weights, random_state(1).weights)
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]


def test_interrupted_save_leaves_old_file_and_no_partial_file(tmp_path, monkeypatch):
    import jaxgng.io.maps as io

    path = save_map(tmp_path / "map.npz", random_state(0))
    before = path.read_bytes()

    def write_half_then_fail(temporary, arrays):
        real_write(temporary, arrays)
        data = temporary.read_bytes()
        temporary.write_bytes(data[: len(data) // 2])
        raise OSError("No space left on device (simulated)")

    real_write = io._write_npz
    monkeypatch.setattr(io, "_write_npz", write_half_then_fail)
    with pytest.raises(OSError, match="simulated"):
        save_map(path, random_state(1), overwrite=True)
    with pytest.raises(OSError, match="simulated"):
        save_map(tmp_path / "new.npz", random_state(1))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]
    np.testing.assert_array_equal(load_map(path).weights, random_state(0).weights)


def test_save_rejects_bad_input(tmp_path):
    state = random_state(0)
    with pytest.raises(ValueError, match=".npz"):
        save_map(tmp_path / "map.bin", state)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        save_map(tmp_path / "no" / "map.npz", state)
    batched = GNGState(
        *(
            jnp.stack([leaf, leaf])
            for leaf in (state.weights, state.error, state.active, state.edges, state.fresh)
        )
    )
    with pytest.raises(ValueError, match="select"):
        save_map(tmp_path / "map.npz", batched)
    with pytest.raises(TypeError, match="GNGState or a \\(nodes, edges\\)"):
        save_map(tmp_path / "map.npz", np.zeros((4, 3), np.float32))
    with pytest.raises(ValueError, match="outside"):
        save_map(tmp_path / "map.npz", (np.zeros((3, 3), np.float32), [[0, 3]]))
    with pytest.raises(ValueError, match="self loop"):
        save_map(tmp_path / "map.npz", (np.zeros((3, 3), np.float32), [[1, 1]]))
    with pytest.raises(TypeError, match="JSON"):
        save_map(tmp_path / "map.npz", state, meta={"f": object()})
    lopsided = GNGState(
        state.weights, state.error, state.active, state.edges.at[0, 1].set(True), state.fresh
    )
    with pytest.raises(ValueError, match="symmetric|inactive"):
        save_map(tmp_path / "map.npz", lopsided)
    assert list(tmp_path.iterdir()) == []


def test_load_rejects_broken_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="map"):
        load_map(tmp_path / "missing.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 this is not really a zip")
    with pytest.raises(ValueError, match="not a readable"):
        load_map(garbage)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a jaxgng map"):
        load_map(foreign)
    plain = tmp_path / "plain.npy"
    np.save(plain, np.zeros(3))
    with pytest.raises(ValueError, match="npy"):
        load_map(plain)
    path = save_map(tmp_path / "map.npz", random_state(0))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ValueError, match="not a readable"):
        load_map(truncated)
    with np.load(path) as archive:
        contents = dict(archive)
    edited = tmp_path / "edited.npz"
    np.savez(edited, **(contents | {"edges": contents["edges"][:5]}))
    with pytest.raises(ValueError, match="broken map: edges"):
        load_map(edited)
    np.savez(edited, **{k: v for k, v in contents.items() if k != "fresh"})
    with pytest.raises(ValueError, match="missing fresh"):
        load_map(edited)
    nan_weights = contents["weights"].copy()
    nan_weights[0, 0] = np.nan
    np.savez(edited, **(contents | {"weights": nan_weights}))
    with pytest.raises(ValueError, match="NaN"):
        load_map(edited)


def test_load_refuses_a_text_file_and_poisoned_errors_naming_the_cause(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("x y z\n1 2 3\n")
    with pytest.raises(ValueError, match="notes.npz is not a jaxgng map") as refused:
        load_map(text)
    assert "pickle" not in str(refused.value)  # numpy's advice, wrong for a map
    path = save_map(tmp_path / "map.npz", random_state(0))
    with np.load(path) as archive:
        contents = dict(archive)
    edited = tmp_path / "edited.npz"
    node = np.flatnonzero(contents["active"])[0]
    for value in (3e38, 1e31, -1.0):
        error = contents["error"].copy()
        error[node] = value
        np.savez(edited, **(contents | {"error": error}))
        with pytest.raises(ValueError, match="edited.npz is a broken map: node errors"):
            load_map(edited)
        poisoned = dataclasses.replace(random_state(0), error=jnp.asarray(error))
        with pytest.raises(ValueError, match="node errors"):
            save_map(tmp_path / "poisoned.npz", poisoned)
    # a version-2 map (one with an origin) must hold its origin
    np.savez(edited, **(contents | {"version": np.array(2)}))
    with pytest.raises(ValueError, match="missing origin"):
        load_map(edited)
    for origin in (np.zeros(2, np.float32), np.array([np.nan, 0, 0], np.float32)):
        np.savez(edited, **(contents | {"version": np.array(2), "origin": origin}))
        with pytest.raises(ValueError, match="broken map: origin"):
            load_map(edited)


def test_load_names_the_file_for_a_malformed_version_meta_or_colour(tmp_path):
    path = save_map(tmp_path / "map.npz", random_state(0))
    with np.load(path) as archive:
        contents = dict(archive)
    edited = tmp_path / "edited.npz"
    for version in (np.array("one"), np.array([1, 1]), np.array(1.5)):
        np.savez(edited, **(contents | {"version": version}))
        with pytest.raises(ValueError, match="edited.npz.*version"):
            load_map(edited)
    for meta in ("[1, 2]", "3", "not json"):
        np.savez(edited, **(contents | {"meta_json": np.array(meta)}))
        with pytest.raises(ValueError, match="edited.npz.*meta"):
            load_map(edited)
    bright = contents["weights"].copy()
    bright[np.flatnonzero(contents["active"])[0], 4] = 7.0
    np.savez(edited, **(contents | {"weights": bright}))
    with pytest.raises(ValueError, match="edited.npz.*colours.*\\[0, 1\\]"):
        load_map(edited)
    # free slots may hold anything finite; only active nodes' colours are checked
    free = contents["weights"].copy()
    free[np.flatnonzero(~contents["active"])[0], 4] = 7.0
    np.savez(edited, **(contents | {"weights": free}))
    np.testing.assert_array_equal(load_map(edited).weights, free)


def test_a_killed_writer_leaves_a_named_temporary_that_the_next_write_removes(tmp_path):
    """A real ``kill -9`` in the middle of save_map; then the next save to the path cleans up."""
    import signal
    import subprocess
    import sys
    import time

    target = tmp_path / "map.npz"
    script = (
        "import sys, time, numpy as np, jaxgng.io.maps as io\n"
        "def stall(temporary, arrays):\n"
        "    temporary.write_bytes(b'half a map')\n"
        "    print('writing', flush=True)\n"
        "    time.sleep(60)\n"
        "io._write_npz = stall\n"
        "m = 4\n"
        "io.save_map(sys.argv[1], (np.zeros((m, 3), np.float32), np.zeros((0, 2), np.int32)))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    writer = subprocess.Popen(
        [sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert writer.stdout.readline().strip() == "writing"
        # a second writer while the first is alive must not delete its temporary file
        other = save_map(tmp_path / "other.npz", random_state(1))
        save_map(target, random_state(2), overwrite=True)
        alive = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp.npz")]
        assert len(alive) == 1 and alive[0].startswith(".map.npz."), alive
        writer.send_signal(signal.SIGKILL)
        writer.wait(timeout=30)
    finally:
        writer.kill()
        writer.wait()
    time.sleep(0.1)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp.npz")] == alive
    save_map(target, random_state(3), overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.npz", "other.npz"]
    np.testing.assert_array_equal(load_map(target).weights, random_state(3).weights)
    assert load_map(other).weights.shape == random_state(1).weights.shape


def test_the_loser_of_a_race_for_a_path_learns_which_file(tmp_path, monkeypatch):
    import jaxgng.io.maps as io

    path = tmp_path / "map.npz"

    def another_process_wins(temporary, arrays):
        real_write(temporary, arrays)
        path.write_bytes(b"the winner")

    real_write = io._write_npz
    monkeypatch.setattr(io, "_write_npz", another_process_wins)
    with pytest.raises(FileExistsError, match="overwrite=True") as error:
        save_map(path, random_state(0))
    assert error.value.filename == str(path)
    assert path.read_bytes() == b"the winner"
    assert [p.name for p in tmp_path.iterdir()] == ["map.npz"]


# --------------------------------------------------------------------------------------------
# Graph and cloud exports


def test_export_graph_ply_reads_back_in_open3d(tmp_path):
    from jaxgng._util.open3d import open3d

    nodes = np.random.default_rng(2).uniform(size=(6, 6)).astype(np.float32)
    edges = np.array([[0, 1], [1, 2], [4, 5]], np.int32)
    path = export_graph_ply(tmp_path / "graph.ply", nodes, edges)
    lineset = open3d().io.read_line_set(str(path))
    np.testing.assert_allclose(np.asarray(lineset.points), nodes[:, :3], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(lineset.lines), edges)
    cloud = read_cloud(path)  # the vertex element alone, with 8-bit colours
    np.testing.assert_allclose(cloud[:, 3:], nodes[:, 3:], atol=0.5 / 255 + 1e-6)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        export_graph_ply(path, nodes, edges)
    export_graph_ply(path, nodes[:, :3], edges[:1], overwrite=True)
    assert len(open3d().io.read_line_set(str(path)).lines) == 1
    with pytest.raises(ValueError, match=".ply"):
        export_graph_ply(tmp_path / "graph.obj", nodes, edges)


def test_graph_to_lineset():
    nodes = np.array([[0, 0, 0, 1, 0, 0], [1, 0, 0, 0, 0, 1], [0, 1, 0, 0, 1, 0]], np.float32)
    lineset = graph_to_lineset(nodes, np.array([[0, 1], [1, 2]]))
    np.testing.assert_array_equal(np.asarray(lineset.lines), [[0, 1], [1, 2]])
    np.testing.assert_allclose(np.asarray(lineset.colors), [[0.5, 0, 0.5], [0, 0.5, 0.5]])
    assert len(graph_to_lineset(nodes[:, :3], np.zeros((0, 2), np.int32)).lines) == 0
    with pytest.raises(ValueError, match=r"\[k, 2\]"):
        graph_to_lineset(nodes, np.array([0, 1, 2]))


def test_write_cloud_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    cloud = np.concatenate([rng.normal(size=(50, 3)), rng.uniform(size=(50, 3))], 1)
    cloud = cloud.astype(np.float32)
    for name in ("cloud.ply", "cloud.pcd"):
        path = write_cloud(tmp_path / name, cloud)
        back = read_cloud(path)
        np.testing.assert_allclose(back[:, :3], cloud[:, :3], atol=1e-6)
        np.testing.assert_allclose(back[:, 3:], cloud[:, 3:], atol=0.5 / 255 + 1e-6)
        with pytest.raises(FileExistsError, match="overwrite=True"):
            write_cloud(path, cloud)
    write_cloud(tmp_path / "cloud.ply", cloud[:7, :3], overwrite=True)
    assert read_cloud(tmp_path / "cloud.ply").shape == (7, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.pcd", "cloud.ply"]
    with pytest.raises(ValueError, match="format"):
        write_cloud(tmp_path / "cloud.txt", cloud)
    with pytest.raises(ValueError, match=r"\[D, 3\] or \[D, 6\]"):
        write_cloud(tmp_path / "c.ply", cloud[:, :4])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        write_cloud(tmp_path / "c.ply", cloud * 300)
    bad = cloud.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        write_cloud(tmp_path / "c.ply", bad)


def test_write_json(tmp_path):
    import json

    data = {"poses": np.eye(4)[:2], "n": np.int32(4), "ok": [True, None], "path": tmp_path}
    path = write_json(tmp_path / "extrinsics.json", data)
    assert json.loads(path.read_text()) == {
        "poses": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]],
        "n": 4,
        "ok": [True, None],
        "path": str(tmp_path),
    }
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_json(path, {})
    write_json(path, {"a": 1}, overwrite=True)
    assert json.loads(path.read_text()) == {"a": 1}
    with pytest.raises(TypeError, match="JSON"):
        write_json(tmp_path / "nan.json", {"x": float("nan")})
    with pytest.raises(TypeError, match="JSON"):
        write_json(tmp_path / "obj.json", {"x": object()})
    assert [p.name for p in tmp_path.iterdir()] == ["extrinsics.json"]


def _write_ply(path, form, properties, rows, extra_element=False):
    """A PLY with one ``vertex`` element of the given (name, ply type, numpy code) properties."""
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(form)
    header = [b"ply", f"format {form} 1.0".encode(), f"element vertex {len(rows)}".encode()]
    header += [f"property {ply} {name}".encode() for name, ply, _ in properties]
    if extra_element:
        header += [b"element face 1", b"property list uchar int vertex_indices"]
    header.append(b"end_header")
    body = b"\n".join(header) + b"\n"
    if order is None:

        def text(value, code):
            return str(int(value)) if code[0] in "iu" else repr(float(value))

        body += b"".join(
            (" ".join(text(v, code) for v, (_, _, code) in zip(row, properties)) + "\n").encode()
            for row in rows
        )
    else:
        dtype = np.dtype([(name, order + code) for name, _, code in properties])
        table = np.zeros(len(rows), dtype)
        for k, (name, _, _) in enumerate(properties):
            table[name] = [row[k] for row in rows]
        body += table.tobytes()
        if extra_element:
            body += struct.pack(order + "Biii", 3, 0, 1, 2)
    path.write_bytes(body)
    return path


def test_ply_vertices_read_without_open3d_equal_open3d(tmp_path, data_dir):
    """The numpy PLY reader gives Open3D's clouds bit for bit, and leaves other PLYs to it."""
    from jaxgng._util.open3d import open3d
    from jaxgng.io.ply import read_ply_vertices

    def by_open3d(path, colors=True):
        cloud = open3d().io.read_point_cloud(str(path))
        xyz = np.asarray(cloud.points, np.float32)
        if colors and cloud.has_colors():
            return np.concatenate([xyz, np.asarray(cloud.colors, np.float32)], 1)
        return xyz

    rng = np.random.default_rng(0)
    n = 200
    xyz = rng.normal(size=(n, 3)) * 3
    rgb = rng.integers(0, 256, size=(n, 3))
    normal = rng.normal(size=(n, 3))
    xyzc = [("x", "float", "f4"), ("y", "float", "f4"), ("z", "float", "f4")]
    colour = [("red", "uchar", "u1"), ("green", "uchar", "u1"), ("blue", "uchar", "u1")]
    normals = [("nx", "float", "f4"), ("ny", "float", "f4"), ("nz", "float", "f4")]
    doubles = [("x", "double", "f8"), ("y", "double", "f8"), ("z", "double", "f8")]
    cases = {  # name: (form, properties, rows, extra element, read by numpy)
        "xyz": ("binary_little_endian", xyzc, xyz, False, True),
        "xyzrgb": ("binary_little_endian", xyzc + colour, np.c_[xyz, rgb], False, True),
        "big_endian": ("binary_big_endian", colour + xyzc, np.c_[rgb, xyz], False, True),
        "double_normals": (
            "binary_little_endian",
            normals + doubles + colour,
            np.c_[normal, xyz, rgb],
            True,
            True,
        ),
        "ascii": ("ascii", xyzc + colour, np.c_[xyz.astype(np.float32), rgb], False, False),
        "float_colour": (
            "binary_little_endian",
            xyzc + [(c, "float", "f4") for c in ("red", "green", "blue")],
            np.c_[xyz, rgb],
            False,
            False,
        ),
    }
    for name, (form, properties, rows, extra, numpy_reads) in cases.items():
        path = _write_ply(tmp_path / f"{name}.ply", form, properties, rows.tolist(), extra)
        for colors in (True, False):
            fast = read_ply_vertices(path, colors=colors)
            assert (fast is not None) == numpy_reads, name
            expected = by_open3d(path, colors)
            got = read_cloud(path, colors=colors)
            assert got.dtype == np.float32 and got.shape == expected.shape, name
            np.testing.assert_array_equal(got, expected, err_msg=name)
    real = data_dir / "clouds" / "7scenes_redkitchen" / "frame-000999.ply"
    assert read_ply_vertices(real) is not None
    np.testing.assert_array_equal(read_cloud(real), by_open3d(real))
