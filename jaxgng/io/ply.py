"""Binary PLY vertices read with numpy, so that reading a cloud does not load Open3D.

Importing Open3D costs about 1.5 s of a command-line fit (``jaxgng fit cloud.ply``), most of a
second run's time outside the fit (2026-12-19, commit 2f114b6, the 2-core CPU VM). Most clouds are
binary PLY files whose first element is ``vertex`` with scalar properties (Open3D, PCL, RealSense
and this library write them so); for those the rows are one structured numpy read. Anything else
(ASCII PLY, a vertex element after another element or holding a list property, coordinates or
colours of another type) returns None and Open3D reads the file. What this gives is what Open3D's
reader gives, bit for bit (``tests/io/test_ply.py`` compares them): float32 xyz, and 8-bit colours
divided by 255; double coordinates of a cloud far from the origin stay float64
(``jaxgng._util.origin``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxgng._util.origin import is_far
from jaxgng.io.filecheck import read_ply_header

_ORDER = {"binary_little_endian": "<", "binary_big_endian": ">"}
_COLOURS = ("red", "green", "blue")


def read_ply_vertices(path, *, colors: bool = True) -> np.ndarray | None:
    """A binary PLY's vertices as f32[D, 6] (xyz + rgb in [0, 1]) or f32[D, 3], else None.

    Double coordinates whose mean lies 256 m or more from the origin come back as float64
    (colours rounded to float32), so that ``fit`` can centre them without loss.

    The file must have passed ``check_cloud_file`` (whole, its header well formed). Returns
    None, reading no data, when the file is not of the kind described in the module docstring.

    Args:
      path: a .ply file.
      colors: keep the colours when the file has them.
    """
    form, elements, offset = read_ply_header(Path(path))
    if form not in _ORDER or not elements or elements[0][0] != "vertex":
        return None
    _, count, properties = elements[0]
    if any(is_list for _, _, is_list in properties):
        return None
    properties = [(name, code) for name, code, _ in properties]
    names = [name for name, _ in properties]
    if "" in names or len(set(names)) != len(names):
        return None
    types = dict(properties)
    if any(types.get(axis) not in ("f4", "f8") for axis in "xyz"):
        return None
    has_color = any(name in types for name in _COLOURS)
    if has_color and any(types.get(name) != "u1" for name in _COLOURS):
        return None
    order = _ORDER[form]
    row = np.dtype([(name, order + code) for name, code in properties])
    with open(path, "rb") as handle:
        handle.seek(offset)
        rows = np.fromfile(handle, dtype=row, count=count)
    if len(rows) != count:  # check_cloud_file promised the bytes; a file changed since
        raise ValueError(f"{path} is truncated: {len(rows)} of {count} vertices")
    # Open3D keeps coordinates and colours as float64, which read_cloud casts to float32 (but
    # for far doubles).
    wide = any(types[axis] == "f8" for axis in "xyz")
    xyz = np.stack([rows[axis] for axis in "xyz"], axis=1)
    dtype = np.float64 if wide and is_far(xyz) else np.float32
    columns = [xyz.astype(dtype, copy=False)]
    if colors and has_color:
        rgb = [(rows[name] / 255.0).astype(np.float32) for name in _COLOURS]
        columns.append(np.stack(rgb, axis=1).astype(dtype))
    return np.concatenate(columns, axis=1) if len(columns) > 1 else columns[0]
