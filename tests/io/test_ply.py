"""jaxgng.io.ply: the numpy PLY reader gives Open3D's clouds bit for bit."""

import struct

import numpy as np

from jaxgng.io import read_cloud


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
