"""Saved maps (``.npz``, reloadable bit for bit), JSON, and graph exports (PLY, LineSet)."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxgng._util.open3d import open3d
from jaxgng._util.origin import choose_origin, shift, state_origin
from jaxgng.gng.state import ERROR_LIMIT, GNGState
from jaxgng.io.atomic import _write_atomically
from jaxgng.io.clouds import _check_cloud

MAP_FORMAT = "jaxgng.map"
MAP_VERSION = 1
# A map with an origin (a cloud far from the origin, GNGState.origin) is written as version 2,
# so that a jaxgng that predates origins refuses it instead of placing it near the origin.
MAP_VERSION_ORIGIN = 2


def save_map(path, state_or_nodes_edges, *, overwrite: bool = False, meta=None) -> Path:
    """Save a fitted map as ``.npz``, atomically, so that ``load_map`` gives it back bit for bit.

    Args:
      path: the ``.npz`` file to write; its folder must exist.
      state_or_nodes_edges: a ``GNGState`` (unbatched), or ``(nodes f32[m, F], edges i32[k, 2])``
        as from ``export_graph``; the latter is stored as a state of capacity m with every slot
        active, zero error, and the edges as a symmetric adjacency. A map far from the origin
        keeps its ``origin`` (float64 nodes far out are stored about their own, as ``fit``
        would: ``jaxgng._util.origin``), so that ``export_graph(load_map(path))`` gives its nodes
        back in float64; such a file is map format version 2, which earlier jaxgng refuses (it
        reads version 1 only) rather than place the map near the origin.
      overwrite: replace an existing file (otherwise FileExistsError).
      meta: an optional JSON-serialisable dict (seed, config, timings, ...) stored beside the
        map; numpy scalars and arrays are converted to Python numbers and lists.

    Returns:
      The path written.
    """
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise ValueError(f"a map file ends in .npz; got {path.name}")
    state = _as_state(state_or_nodes_edges)
    if meta is not None and not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict or None; got {type(meta).__name__}")
    try:
        meta_json = json.dumps({} if meta is None else meta, default=_jsonable)
    except (TypeError, ValueError) as error:
        raise TypeError(f"meta must be JSON-serialisable ({error})") from None
    origin = state_origin(state)
    arrays = {
        "format": np.array(MAP_FORMAT),
        "version": np.array(MAP_VERSION if origin is None else MAP_VERSION_ORIGIN, np.int64),
        "meta_json": np.array(meta_json),
        **{field: np.asarray(getattr(state, field)) for field in _STATE_FIELDS},
    }
    if origin is not None:
        arrays["origin"] = np.asarray(state.origin, np.float32)
    return _write_atomically(path, lambda temporary: _write_npz(temporary, arrays), overwrite)


def load_map(path, *, return_meta: bool = False):
    """Load a map written by ``save_map``, checking that it is one.

    Args:
      path: the ``.npz`` file.
      return_meta: also return the ``meta`` dict stored with it.

    Returns:
      The ``GNGState`` (jax arrays, bit-identical to what was saved), or ``(state, meta)``.

    Raises:
      FileNotFoundError: no such file.
      ValueError: the file is not a readable jaxgng map, or its contents are inconsistent.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such map file: {path}")
    with open(path, "rb") as handle:
        start = handle.read(6)
    if not start.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        # numpy would read a text file as a pickle and advise allow_pickle: never for a map
        kind = "a .npy array" if start.startswith(b"\x93NUMPY") else "not a zip archive"
        raise ValueError(
            f"{path} is not a jaxgng map: a map is a .npz (zip) file written by "
            f"jaxgng.save_map, and this is {'empty' if not start else kind}"
        )
    unreadable = (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError)
    try:
        archive = np.load(path, allow_pickle=False)
    except unreadable as error:
        raise ValueError(f"{path} is not a readable .npz map file ({error})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ValueError(f"{path} is a .npy array, not a jaxgng map (.npz)")
    try:
        with archive:
            contents = {name: archive[name] for name in archive.files}
    except unreadable as error:
        raise ValueError(f"{path} is not a readable .npz map file ({error})") from None
    if str(contents.get("format", "")) != MAP_FORMAT:
        raise ValueError(f"{path} is not a jaxgng map (no '{MAP_FORMAT}' format entry)")
    version = contents.get("version", np.array(-1))
    if version.shape != () or not np.issubdtype(version.dtype, np.integer):
        raise ValueError(f"{path} is a broken map: its version is {version!r}, not one integer")
    if int(version) not in (MAP_VERSION, MAP_VERSION_ORIGIN):
        raise ValueError(
            f"{path} is map format version {int(version)}; this jaxgng reads {MAP_VERSION} and "
            f"{MAP_VERSION_ORIGIN}"
        )
    needed = (*_STATE_FIELDS, "meta_json")
    if int(version) == MAP_VERSION_ORIGIN:
        needed += ("origin",)
    missing = [name for name in needed if name not in contents]
    if missing:
        raise ValueError(f"{path} is a broken map: missing {', '.join(missing)}")
    try:
        _check_state_arrays(contents)
        origin = (
            _check_origin(contents.get("origin")) if int(version) == MAP_VERSION_ORIGIN else None
        )
    except ValueError as error:
        raise ValueError(f"{path} is a broken map: {error}") from None
    try:
        meta = json.loads(str(contents["meta_json"]))
    except ValueError as error:
        raise ValueError(f"{path} is a broken map: its meta_json is not JSON ({error})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path} is a broken map: its meta is {type(meta).__name__}, not a dict")
    state = GNGState(**{field: jnp.asarray(contents[field]) for field in _STATE_FIELDS})
    if origin is not None:
        state = dataclasses.replace(state, origin=jnp.asarray(origin))
    return (state, meta) if return_meta else state


_STATE_FIELDS = ("weights", "error", "active", "edges", "fresh")


def _jsonable(value):
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _as_state(value) -> GNGState:
    if isinstance(value, GNGState):
        arrays = {field: np.asarray(getattr(value, field)) for field in _STATE_FIELDS}
        if arrays["weights"].ndim != 2:
            raise ValueError(
                f"save_map takes one network; this state has shape {arrays['weights'].shape} "
                "(a batch from fit_batch): save jaxgng.select(state, camera)"
            )
        _check_state_arrays(arrays)
        if value.origin is not None:
            _check_origin(np.asarray(value.origin))
        return value
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise TypeError(
            "save_map takes a GNGState or a (nodes, edges) pair as from export_graph; "
            f"got {type(value).__name__}"
        )
    nodes, edges = _check_graph(*value)
    m = len(nodes)
    adjacency = np.zeros((m, m), bool)
    adjacency[edges[:, 0], edges[:, 1]] = True
    adjacency |= adjacency.T
    # float64 nodes far from the origin (export_graph's, of a far map): about their own origin
    origin = choose_origin(nodes[:, :3]) if nodes.dtype == np.float64 and m else None
    return GNGState(
        weights=shift(nodes, origin),
        error=np.zeros(m, np.float32),
        active=np.ones(m, bool),
        edges=adjacency,
        fresh=np.zeros(m, bool),
        origin=None if origin is None else np.asarray(origin, np.float32),
    )


def _check_state_arrays(arrays: dict) -> None:
    weights = arrays["weights"]
    if weights.ndim != 2 or weights.shape[1] not in (3, 6) or weights.dtype != np.float32:
        raise ValueError(f"weights must be f32[M, 3 | 6]; got {weights.dtype}{list(weights.shape)}")
    m = weights.shape[0]
    expected = {"error": (np.float32, (m,)), "active": (np.bool_, (m,)), "fresh": (np.bool_, (m,))}
    expected["edges"] = (np.bool_, (m, m))
    for name, (dtype, shape) in expected.items():
        array = arrays[name]
        if array.dtype != dtype or array.shape != shape:
            raise ValueError(
                f"{name} must be {np.dtype(dtype).name}{list(shape)} for {m} node slots; "
                f"got {array.dtype}{list(array.shape)}"
            )
    if not (np.all(np.isfinite(weights)) and np.all(np.isfinite(arrays["error"]))):
        raise ValueError("weights or error hold NaN or infinite values")
    error = arrays["error"]
    if error.size and (error.min() < 0 or error.max() >= ERROR_LIMIT):
        raise ValueError(
            f"node errors must lie in [0, {ERROR_LIMIT:g}) (a fit accumulates distances); got "
            f"[{error.min():g}, {error.max():g}]"
        )
    edges, active = arrays["edges"], arrays["active"]
    colours = weights[active, 3:]
    if colours.size and (colours.min() < 0 or colours.max() > 1):
        raise ValueError(
            f"node colours must lie in [0, 1]; got [{colours.min():g}, {colours.max():g}]"
        )
    if not np.array_equal(edges, edges.T) or np.any(np.diagonal(edges)):
        raise ValueError("edges must be symmetric with no self loops")
    if np.any(edges & ~(active[:, None] & active[None, :])):
        raise ValueError("an edge touches an inactive node slot")


def _check_origin(origin) -> np.ndarray:
    """A stored map origin, checked: f32[3], finite."""
    if origin is None or origin.shape != (3,) or origin.dtype != np.float32:
        got = "none" if origin is None else f"{origin.dtype}{list(origin.shape)}"
        raise ValueError(f"origin must be float32[3] (whole metres); got {got}")
    if not np.all(np.isfinite(origin)):
        raise ValueError("origin holds NaN or infinite values")
    return origin


def _check_graph(nodes, edges) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (``io.clouds._check_cloud``: f32, or f64 far from the origin) and i32 edges."""
    nodes = _check_cloud(nodes, "nodes")
    edges = np.asarray(edges)
    if edges.size == 0:
        edges = np.zeros((0, 2), np.int32)
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"edges must be [k, 2] node index pairs; got shape {edges.shape}")
    if not np.issubdtype(edges.dtype, np.integer):
        raise TypeError(f"edges must hold integer node indices; got {edges.dtype}")
    if edges.size and (edges.min() < 0 or edges.max() >= len(nodes)):
        raise ValueError(f"edges index nodes outside 0..{len(nodes) - 1}")
    if np.any(edges[:, 0] == edges[:, 1]):
        raise ValueError("edges hold a self loop (i, i)")
    return nodes, edges.astype(np.int32)


def write_json(path, data, *, overwrite: bool = False) -> Path:
    """Write ``data`` as indented JSON (extrinsics, summaries), atomically.

    numpy scalars and arrays become numbers and nested lists, dataclasses dicts, paths strings.

    Returns:
      The path written.
    """
    path = Path(path)
    try:
        text = json.dumps(data, indent=2, default=_jsonable, allow_nan=False) + "\n"
    except (TypeError, ValueError) as error:
        raise TypeError(f"cannot write {path.name} as JSON ({error})") from None
    return _write_atomically(path, lambda temporary: temporary.write_text(text), overwrite)


def _write_npz(path: Path, arrays: dict) -> None:
    with open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def export_graph_ply(path, nodes, edges, *, overwrite: bool = False) -> Path:
    """Write a graph as a binary PLY: a vertex element (x, y, z [, red, green, blue]) and an edge
    element (vertex1, vertex2), as Open3D's ``read_line_set`` and MeshLab read it.

    Args:
      path: the ``.ply`` file to write.
      nodes: f32[m, 3 | 6] node positions (and colours in [0, 1]); float64 nodes far from the
        origin (``export_graph``'s of a far map: ``jaxgng._util.origin``) are written as doubles,
        which float would round to 0.5 m at UTM northings.
      edges: i32[k, 2] node index pairs.
      overwrite: replace an existing file.

    Returns:
      The path written.
    """
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise ValueError(f"a graph export ends in .ply; got {path.name}")
    nodes, edges = _check_graph(nodes, edges)
    colored = nodes.shape[1] == 6
    wide = nodes.dtype == np.float64  # _check_cloud keeps float64 only far from the origin
    vertex_type = [(axis, "<f8" if wide else "<f4") for axis in "xyz"]
    if colored:
        vertex_type += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.zeros(len(nodes), dtype=vertex_type)
    for axis, name in enumerate("xyz"):
        vertices[name] = nodes[:, axis]
    if colored:
        rgb = np.round(nodes[:, 3:] * 255).astype(np.uint8)
        for channel, name in enumerate(("red", "green", "blue")):
            vertices[name] = rgb[:, channel]
    lines = np.zeros(len(edges), dtype=[("vertex1", "<i4"), ("vertex2", "<i4")])
    lines["vertex1"], lines["vertex2"] = edges[:, 0], edges[:, 1]
    scalar = "double" if wide else "float"
    properties = "".join(f"property {scalar} {name}\n" for name in "xyz")
    if colored:
        properties += "".join(f"property uchar {name}\n" for name in ("red", "green", "blue"))
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment jaxgng topological map\n"
        f"element vertex {len(nodes)}\n{properties}"
        f"element edge {len(edges)}\nproperty int vertex1\nproperty int vertex2\nend_header\n"
    )

    def write(temporary: Path) -> None:
        with open(temporary, "wb") as handle:
            handle.write(header.encode("ascii"))
            handle.write(vertices.tobytes())
            handle.write(lines.tobytes())

    return _write_atomically(path, write, overwrite=overwrite)


def graph_to_lineset(nodes, edges):
    """A graph as ``open3d.geometry.LineSet``; each line coloured by its end nodes' mean colour.

    Args:
      nodes: f32[m, 3 | 6].
      edges: i32[k, 2].
    """
    nodes, edges = _check_graph(nodes, edges)
    o3d = open3d()
    lineset = o3d.geometry.LineSet(
        o3d.utility.Vector3dVector(nodes[:, :3].astype(np.float64)),
        o3d.utility.Vector2iVector(edges.astype(np.int32)),
    )
    if nodes.shape[1] == 6 and len(edges):
        colours = 0.5 * (nodes[edges[:, 0], 3:] + nodes[edges[:, 1], 3:])
        lineset.colors = o3d.utility.Vector3dVector(colours.astype(np.float64))
    return lineset
