"""jaxgng.io.maps: map files (round trips, refusals, interrupted and racing writers,
damaged files), graph exports and JSON."""

import dataclasses
import os

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgng.gng.state import GNGState
from jaxgng.io import export_graph_ply, graph_to_lineset, load_map, read_cloud, save_map, write_json
from tests.helpers import cut, png_bytes, small_state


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


# --- graph exports and JSON ----------------------------------------------------------------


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
