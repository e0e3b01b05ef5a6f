"""The fault suite: every file type jaxgng reads, damaged the ways files get damaged.

Each input (PLY, PCD, text clouds, PNG/JPEG colour and depth, PGM, intrinsics, poses, ``.npz``
maps) is truncated at several offsets, emptied, replaced by a file of another type and, where
it holds numbers, given NaN/Inf. Each must raise a clear error naming the file (or, where the
README says so, warn and give a correct result), and the command line must exit non-zero
without leaving any file behind. Small generated files only: the suite runs in seconds.
"""

import zlib

import numpy as np
import pytest

from jaxgng._util.open3d import open3d
from jaxgng.cli import main
from jaxgng.gng.state import GNGState
from jaxgng.io import (
    Intrinsics,
    load_map,
    read_cloud,
    read_color,
    read_depth,
    read_gravity,
    read_gt_log,
    read_pose,
    read_slambook_poses,
    save_map,
)

CLOUD_KINDS = {
    "binary.ply": {},
    "ascii.ply": {"write_ascii": True},
    "binary.pcd": {},
    "ascii.pcd": {"write_ascii": True},
    "compressed.pcd": {"compressed": True},
    "cloud.pts": {},
}
FRACTIONS = (0.02, 0.3, 0.6, 0.9, 0.995)


def cloud_points(n=300, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 3)), rng.uniform(0, 1, (n, 3))


def write_open3d_cloud(path, xyz, rgb=None, **options):
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    if rgb is not None:
        pcd.colors = o3d.utility.Vector3dVector(rgb)
    assert o3d.io.write_point_cloud(str(path), pcd, **options)
    return path


def cut(source, target, length):
    target.write_bytes(source.read_bytes()[:length])
    return target


def listing(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.err


# --------------------------------------------------------------------------------------------
# Clouds


@pytest.fixture(scope="module")
def whole_clouds(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clouds")
    xyz, rgb = cloud_points()
    return {
        name: write_open3d_cloud(folder / name, xyz, rgb, **options)
        for name, options in CLOUD_KINDS.items()
    }


@pytest.mark.parametrize("name", CLOUD_KINDS)
def test_whole_clouds_read_back(whole_clouds, name):
    xyz, rgb = cloud_points()
    got = read_cloud(whole_clouds[name])
    assert got.shape == (300, 6)
    np.testing.assert_allclose(got[:, :3], xyz, atol=1e-4)
    np.testing.assert_allclose(got[:, 3:], rgb, atol=1 / 255 + 1e-6)


@pytest.mark.parametrize("fraction", FRACTIONS)
@pytest.mark.parametrize("name", CLOUD_KINDS)
def test_truncated_cloud_is_refused_naming_the_file(whole_clouds, tmp_path, name, fraction):
    source = whole_clouds[name]
    size = source.stat().st_size
    damaged = cut(source, tmp_path / f"cut-{name}", int(size * fraction))
    with pytest.raises(ValueError, match="cut-") as error:
        read_cloud(damaged)
    assert "is truncated" in str(error.value) or "header" in str(error.value), error.value


@pytest.mark.parametrize("name", ["binary.ply", "binary.pcd", "compressed.pcd"])
def test_binary_cloud_short_by_one_byte_is_refused(whole_clouds, tmp_path, name):
    source = whole_clouds[name]
    damaged = cut(source, tmp_path / name, source.stat().st_size - 1)
    with pytest.raises(ValueError, match="is truncated"):
        read_cloud(damaged)


@pytest.mark.parametrize("suffix", [".xyz", ".xyzrgb", ".xyzn"])
@pytest.mark.parametrize("row", [0, 150, 299])
def test_text_cloud_cut_inside_a_row_is_refused(tmp_path, suffix, row):
    xyz, rgb = cloud_points()
    source = tmp_path / f"whole{suffix}"
    np.savetxt(source, xyz if suffix == ".xyz" else np.concatenate([xyz, rgb], axis=1))
    lines = source.read_bytes().splitlines(keepends=True)
    start = sum(len(line) for line in lines[:row])
    first_number = lines[row].index(b" ")
    damaged = cut(source, tmp_path / f"cut{suffix}", start + first_number + 2)
    with pytest.raises(ValueError, match="is truncated"):
        read_cloud(damaged)
    assert len(read_cloud(source)) == 300


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".pts"])
def test_empty_and_foreign_cloud_files_are_refused(tmp_path, suffix):
    empty = tmp_path / f"empty{suffix}"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="is empty"):
        read_cloud(empty)
    png = tmp_path / f"picture{suffix}"
    png.write_bytes(png_bytes(np.zeros((4, 4, 3), np.uint8)))
    with pytest.raises(ValueError, match="picture"):
        read_cloud(png)
    prose = tmp_path / f"prose{suffix}"
    prose.write_text("this is a letter, not a cloud\n")
    with pytest.raises(ValueError, match="prose"):
        read_cloud(prose)


def test_ply_with_more_elements_and_faces_is_read_whole(tmp_path):
    """The size check counts every element: edges after vertices, list-valued faces."""
    from jaxgng.io import export_graph_ply

    nodes = np.random.default_rng(2).uniform(size=(20, 6)).astype(np.float32)
    edges = np.array([[0, 1], [1, 2], [5, 7]], np.int32)
    graph = export_graph_ply(tmp_path / "graph.ply", nodes, edges)
    np.testing.assert_allclose(read_cloud(graph)[:, :3], nodes[:, :3])
    with pytest.raises(ValueError, match="is truncated.*3 edge"):
        read_cloud(cut(graph, tmp_path / "short.ply", graph.stat().st_size - 4))
    o3d = open3d()
    mesh = o3d.geometry.TriangleMesh.create_box()
    for ascii_ in (False, True):
        path = tmp_path / f"mesh-{ascii_}.ply"
        assert o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=ascii_)
        assert read_cloud(path).shape == (8, 3)
        with pytest.raises(ValueError, match="is truncated"):
            read_cloud(cut(path, tmp_path / f"cut-{ascii_}.ply", path.stat().st_size // 2))


def test_nan_rows_in_a_cloud_are_read_as_they_are(tmp_path):
    """read_cloud returns what the file holds; fit (and the CLI) drop such rows with a warning."""
    xyz, rgb = cloud_points()
    xyz[[3, 50]] = [np.nan, 0, 0], [0, np.inf, 0]
    path = write_open3d_cloud(tmp_path / "nan.ply", xyz, rgb)
    got = read_cloud(path)
    assert got.shape == (300, 6)
    np.testing.assert_array_equal(np.isfinite(got).all(axis=1), np.isfinite(xyz).all(axis=1))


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


def fit_must_not_run(*args, **kwargs):
    raise AssertionError("the fit ran although an input was unusable")


@pytest.fixture
def no_work(monkeypatch):
    """Any fit (one map, or calibrate's build_map) fails the test: refusals come before it."""
    import jaxgng
    import jaxgng.calibration.build

    monkeypatch.setattr(jaxgng, "fit", fit_must_not_run)
    monkeypatch.setattr(jaxgng.calibration.build, "build_map", fit_must_not_run)


# --------------------------------------------------------------------------------------------
# Images: colour PNG / JPEG, 16-bit depth PNG, PGM


def png_bytes(image):
    """A PNG written by hand (8-bit RGB or 16-bit grey), so the test does not trust a writer."""
    height, width = image.shape[:2]
    if image.dtype == np.uint16:
        kind, rows = 0, image.astype(">u2").reshape(height, -1).view(np.uint8)
    else:
        kind, rows = 2, image.reshape(height, -1)
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)

    def chunk(name, body):
        return (
            len(body).to_bytes(4, "big") + name + body + zlib.crc32(name + body).to_bytes(4, "big")
        )

    header = width.to_bytes(4, "big") + height.to_bytes(4, "big")
    header += bytes([16 if image.dtype == np.uint16 else 8, kind, 0, 0, 0])
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(3)
    depth = rng.integers(500, 4000, (48, 64), dtype=np.uint16)
    # smooth, so that the JPEG round trip stays close
    rows, cols = np.mgrid[0:48, 0:64]
    colour = np.stack([rows * 5, cols * 4, (rows + cols) * 2], axis=2).astype(np.uint8)
    (folder / "depth.png").write_bytes(png_bytes(depth))
    (folder / "color.png").write_bytes(png_bytes(colour))
    o3d = open3d()
    assert o3d.io.write_image(str(folder / "color.jpg"), o3d.geometry.Image(colour), quality=90)
    (folder / "depth.pgm").write_bytes(b"P5\n64 48\n65535\n" + depth.astype(">u2").tobytes())
    return {"folder": folder, "depth": depth, "colour": colour}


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


# --------------------------------------------------------------------------------------------
# Intrinsics, poses, gravity, logs


INTRINSICS = "525.0 0 319.5\n0 525.0 239.5\n0 0 1\n"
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


# --------------------------------------------------------------------------------------------
# Maps (.npz)


def small_state(m=12, seed=0):
    rng = np.random.default_rng(seed)
    weights = rng.uniform(0, 1, (m, 6)).astype(np.float32)
    upper = np.triu(rng.uniform(size=(m, m)) < 0.3, 1)
    return GNGState(
        weights=weights,
        error=np.zeros(m, np.float32),
        active=np.ones(m, bool),
        edges=upper | upper.T,
        fresh=np.zeros(m, bool),
    )


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.3, 0.6, 0.9, 0.999])
def test_truncated_map_is_refused_naming_the_file(tmp_path, fraction):
    whole = save_map(tmp_path / "map.npz", small_state())
    damaged = cut(whole, tmp_path / "cut.npz", int(whole.stat().st_size * fraction))
    with pytest.raises(ValueError, match="cut.npz"):
        load_map(damaged)


def test_foreign_and_poisoned_maps_are_refused(tmp_path):
    picture = tmp_path / "picture.npz"
    picture.write_bytes(png_bytes(np.zeros((4, 4, 3), np.uint8)))
    with pytest.raises(ValueError, match="picture.npz"):
        load_map(picture)
    whole = save_map(tmp_path / "map.npz", small_state())
    with np.load(whole) as archive:
        contents = dict(archive)
    for bad in (np.nan, np.inf, -np.inf):
        weights = contents["weights"].copy()
        weights[2, 1] = bad
        poisoned = tmp_path / f"poisoned-{bad}.npz"
        np.savez(poisoned, **(contents | {"weights": weights}))
        with pytest.raises(ValueError, match="poisoned.*NaN or infinite"):
            load_map(poisoned)


def test_cli_refuses_a_broken_map_before_fitting_the_other_input(
    whole_clouds, tmp_path, capsys, no_work
):
    whole = save_map(tmp_path / "map.npz", small_state())
    damaged = cut(whole, tmp_path / "cut.npz", whole.stat().st_size // 2)
    before = listing(tmp_path)
    code, err = run_cli(capsys, "register", whole_clouds["binary.ply"], damaged)
    assert code == 1 and "cut.npz" in err and "fit ran" not in err, err
    assert listing(tmp_path) == before
