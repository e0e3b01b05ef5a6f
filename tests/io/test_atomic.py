"""jaxgng.io.atomic: outputs that are whole or absent (issue 31): every written file is
checked before its rename (a real full disk where a tmpfs can be mounted), a command's
outputs move all or none, a symbolic link is written through."""

import json
import re

import numpy as np
import pytest

from jaxgng.io import export_graph_ply, read_cloud, save_map, write_cloud, write_json
from jaxgng.io.atomic import OutputSet, WriteFailed, _write_atomically
from tests.helpers import files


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


def test_an_output_that_is_a_symbolic_link_is_written_through_to_its_target(tmp_path):
    target = write_json(tmp_path / "real.json", {"run": 1})
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_json(link, {"run": 2}, overwrite=True)
    assert link.is_symlink() and json.loads(target.read_text()) == {"run": 2}
    assert files(tmp_path) == ["link.json", "real.json"]
