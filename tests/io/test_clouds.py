"""jaxgng.io.clouds: read_cloud and write_cloud, and every cloud format damaged the ways
files get damaged (truncated, emptied, foreign, NaN rows)."""

import numpy as np
import pytest

from jaxgng._util.open3d import open3d
from jaxgng.io import read_cloud, write_cloud
from tests.helpers import CLOUD_KINDS, cloud_points, cut, png_bytes, write_open3d_cloud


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


# --- damaged clouds (the fault suite) -------------------------------------------------------


FRACTIONS = (0.02, 0.3, 0.6, 0.9, 0.995)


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
