"""Is an input file whole? Header-against-size checks run before a reader trusts a file.

Open3D reads a truncated PLY or PCD as zeros or uninitialised memory (it only prints
"RPly: Error reading ..." to stderr), and a cut PNG or JPEG as an image with missing rows. So
every cloud and image file is checked here first, from its own header: the number of rows or
bytes it promises against what it holds. Each check raises ``ValueError`` naming the file.

What cannot be told apart: a plain text cloud (.xyz, .xyzrgb, .xyzn) carries no count, so one
cut at a line end or inside its last number looks whole; a cut that leaves the last line short
of numbers is caught. The same holds for the last line of an ASCII PLY, PCD or .pts file.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

# PLY scalar type names (both naming schemes of the PLY format) -> numpy type codes without
# byte order; the digit is the size in bytes
PLY_TYPES = {
    **dict.fromkeys(("char", "int8"), "i1"),
    **dict.fromkeys(("uchar", "uint8"), "u1"),
    **dict.fromkeys(("short", "int16"), "i2"),
    **dict.fromkeys(("ushort", "uint16"), "u2"),
    **dict.fromkeys(("int", "int32"), "i4"),
    **dict.fromkeys(("uint", "uint32"), "u4"),
    **dict.fromkeys(("float", "float32"), "f4"),
    **dict.fromkeys(("double", "float64"), "f8"),
}
_TEXT_WIDTHS = {".xyz": 3, ".xyzrgb": 6, ".xyzn": 6}  # numbers per line
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_cloud_file(path) -> None:
    """Raise ``ValueError`` when a cloud file is empty, truncated or not of its suffix's format.

    Binary PLY and PCD files are checked from their header and size without reading the rest.
    """
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"{path} is empty")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        _check_ply(path, size)
    elif suffix == ".pcd":
        _check_pcd(path, size)
    elif suffix == ".pts":
        _check_pts(path, path.read_bytes())
    else:
        _check_text_rows(path, path.read_bytes().splitlines(), _TEXT_WIDTHS.get(suffix))


def check_image_file(path) -> None:
    """Raise ``ValueError`` when a PNG or JPEG file is empty, truncated or damaged."""
    path = Path(path)
    data = path.read_bytes()
    if not data:
        raise ValueError(f"{path} is empty")
    if data.startswith(_PNG_SIGNATURE):
        _check_png(path, data)
    elif data.startswith(b"\xff\xd8"):
        _check_jpeg(path, data)
    else:
        raise ValueError(
            f"{path} is not an image jaxgng reads (PNG or JPEG): it starts {data[:8]!r}"
        )


# --- clouds -----------------------------------------------------------------------------------


def _read_header(path: Path, last: bytes) -> tuple[list[str], int]:
    """The header lines up to and including the one starting with ``last``, and the data offset."""
    with open(path, "rb") as handle:
        data = handle.read(1 << 16)
        while last not in data:  # headers are short; keep reading only while the marker is missing
            more = handle.read(1 << 20)
            if not more:
                break
            data += more
    lines, position = [], 0
    while True:
        end = data.find(b"\n", position)
        if end < 0:
            raise ValueError(
                f"{path} is truncated: its header ends before a '{last.decode()}' line"
            )
        line = data[position:end].rstrip(b"\r")
        position = end + 1
        try:
            lines.append(line.decode("ascii").strip())
        except UnicodeDecodeError:
            raise ValueError(f"{path}: the header holds non-text bytes (a broken file?)") from None
        if line.strip().startswith(last):
            return lines, position


def read_ply_header(path: Path):
    """A PLY's header: ``(format, elements, data offset)``.

    ``elements`` is a list of ``[name, count, properties]``, each property
    ``(name, type code, is_list)`` with a ``PLY_TYPES`` code (a list's is that of its count).

    Raises:
      ValueError: the file does not start with 'ply' or a header line is broken.
    """
    with open(path, "rb") as handle:
        if handle.read(3) != b"ply":
            raise ValueError(f"{path} is not a PLY file (it does not start with 'ply')")
    lines, offset = _read_header(path, b"end_header")
    form, elements = None, []
    for line in lines[1:-1]:
        words = line.split()
        try:
            if words[:1] == ["format"]:
                form = words[1]
            elif words[:1] == ["element"]:
                elements.append([words[1], int(words[2]), []])
            elif words[:2] == ["property", "list"]:
                # (a property without a name is left for the reader to judge)
                elements[-1][2].append(("".join(words[4:5]), PLY_TYPES[words[2]], True))
            elif words[:1] == ["property"]:
                elements[-1][2].append(("".join(words[2:3]), PLY_TYPES[words[1]], False))
        except (IndexError, KeyError, ValueError):
            raise ValueError(f"{path}: broken PLY header line {line!r}") from None
    return form, elements, offset


def _check_ply(path: Path, size: int) -> None:
    form, elements, offset = read_ply_header(path)
    if form not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"{path}: unknown PLY format {form!r}")
    if any(count < 0 for _, count, _ in elements):
        raise ValueError(f"{path}: a PLY element has a negative count")
    described = ", ".join(f"{count} {name}" for name, count, _ in elements)
    if form == "ascii":
        rows = sum(count for _, count, _ in elements)
        last = elements[-1][2] if elements else []
        # a row of scalars has one number per property; list rows vary, so are not counted
        width = len(last) if last and not any(is_list for _, _, is_list in last) else None
        body = path.read_bytes()[offset:]
        _check_ascii_rows(path, body, rows, width, f"its {described}")
        return
    # binary: a row of scalars has a fixed size; a list row holds at least its count
    needed = sum(count * sum(int(code[1]) for _, code, _ in props) for _, count, props in elements)
    if size - offset < needed:
        raise ValueError(
            f"{path} is truncated: {size - offset} bytes after the header, but its "
            f"{described} need {needed} bytes"
        )


def _check_pcd(path: Path, size: int) -> None:
    lines, offset = _read_header(path, b"DATA")
    fields = {}
    for line in lines:
        words = line.split()
        if words and not words[0].startswith("#"):
            fields[words[0].upper()] = words[1:]
    try:
        sizes = [int(value) for value in fields["SIZE"]]
        counts = [int(value) for value in fields.get("COUNT", ["1"] * len(sizes))]
        if "POINTS" in fields:
            points = int(fields["POINTS"][0])
        else:
            points = int(fields["WIDTH"][0]) * int(fields.get("HEIGHT", ["1"])[0])
        kind = fields["DATA"][0].lower()
    except (KeyError, IndexError, ValueError):
        raise ValueError(
            f"{path} is not a PCD file (no valid SIZE / POINTS / DATA header)"
        ) from None
    if len(counts) != len(sizes) or points < 0:
        raise ValueError(f"{path}: broken PCD header (SIZE and COUNT differ in length)")
    if kind == "ascii":
        body = path.read_bytes()[offset:]
        _check_ascii_rows(path, body, points, sum(counts), f"its {points} points")
        return
    if kind == "binary":
        needed = points * sum(size * count for size, count in zip(sizes, counts))
    elif kind == "binary_compressed":
        with open(path, "rb") as handle:
            handle.seek(offset)
            field = handle.read(4)
        if len(field) < 4:
            raise ValueError(f"{path} is truncated: no compressed-size field after the header")
        needed = 8 + struct.unpack("<I", field)[0]
    else:
        raise ValueError(f"{path}: unknown PCD DATA kind {kind!r}")
    if size - offset < needed:
        raise ValueError(
            f"{path} is truncated: {size - offset} bytes after the header; "
            f"{points} points need {needed} bytes"
        )


def _check_pts(path: Path, data: bytes) -> None:
    lines = data.splitlines()
    try:
        points = int(lines[0].split()[0])
    except (IndexError, ValueError):
        raise ValueError(
            f"{path} is not a .pts cloud (its first line is not a point count)"
        ) from None
    width = len(lines[1].split()) if len(lines) > 1 else None
    _check_ascii_rows(path, b"\n".join(lines[1:]), points, width, f"its first line's {points}")


def _check_ascii_rows(path: Path, body: bytes, rows: int, width, promised: str) -> None:
    """At least ``rows`` lines, the last of them holding ``width`` numbers (None: not checked)."""
    lines = [line for line in body.splitlines() if line.strip()]
    if len(lines) < rows:
        raise ValueError(f"{path} is truncated: {len(lines)} data lines; {promised} need {rows}")
    if rows and width is not None:
        _check_text_rows(path, lines[:rows], width)


def _check_text_rows(path: Path, lines: list[bytes], width: int | None = None) -> None:
    """A cut last line has fewer numbers than the first (or than the header's ``width``)."""
    lines = [line for line in lines if line.strip()]
    if not lines:
        raise ValueError(f"{path} holds no points")
    width = len(lines[0].split()) if width is None else width
    if len(lines[-1].split()) != width:
        raise ValueError(
            f"{path} is truncated: its last line holds {len(lines[-1].split())} numbers, "
            f"not {width}"
        )


# --- images -----------------------------------------------------------------------------------


def _check_png(path: Path, data: bytes) -> None:
    position, compressed = len(_PNG_SIGNATURE), []
    while True:
        if position + 8 > len(data):
            raise ValueError(f"{path} is truncated: the PNG ends before its IEND chunk")
        length, kind = struct.unpack(">I4s", data[position : position + 8])
        body = data[position + 8 : position + 8 + length]
        crc = data[position + 8 + length : position + 12 + length]
        if len(body) < length or len(crc) < 4:
            raise ValueError(f"{path} is truncated: its {kind.decode('latin-1')} chunk is cut")
        if zlib.crc32(kind + body) != struct.unpack(">I", crc)[0]:
            raise ValueError(f"{path} is damaged: the {kind.decode('latin-1')} chunk fails its CRC")
        if kind == b"IDAT":
            compressed.append(body)
        if kind == b"IEND":
            break
        position += 12 + length
    stream = zlib.decompressobj()
    try:
        stream.decompress(b"".join(compressed))
    except zlib.error as error:
        raise ValueError(
            f"{path} is damaged: its image data does not decompress ({error})"
        ) from None
    if not stream.eof:
        raise ValueError(f"{path} is truncated: its image data stream is incomplete")


def _check_jpeg(path: Path, data: bytes) -> None:
    """Walk the JPEG markers from SOI to EOI; entropy-coded data is skipped to the next marker."""
    position = 2
    while True:
        if position + 2 > len(data):
            raise ValueError(f"{path} is truncated: the JPEG ends before its end-of-image marker")
        if data[position] != 0xFF:
            raise ValueError(f"{path} is damaged: no JPEG marker at byte {position}")
        marker = data[position + 1]
        if marker == 0xFF:  # fill byte
            position += 1
            continue
        if marker == 0xD9:  # end of image
            return
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            position += 2
            continue
        if position + 4 > len(data):
            raise ValueError(f"{path} is truncated inside a JPEG segment header")
        position += 2 + struct.unpack(">H", data[position + 2 : position + 4])[0]
        if marker == 0xDA:  # start of scan: skip the entropy-coded data
            position = _next_jpeg_marker(data, position)


def _next_jpeg_marker(data: bytes, position: int) -> int:
    # inside scan data 0xFF is followed by 0x00 (stuffing) or a restart marker 0xD0-0xD7
    while True:
        position = data.find(b"\xff", position)
        if position < 0 or position + 1 >= len(data):
            return len(data)
        following = data[position + 1]
        if following == 0x00 or 0xD0 <= following <= 0xD7:
            position += 2
        else:
            return position
