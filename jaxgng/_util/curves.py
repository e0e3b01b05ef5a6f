"""Hilbert codes: an order of 3D points in which every run of consecutive points is compact.

Both nearest-node searches (the winners of batch learning and ``assign``) sort the points along
a space-filling curve and search each run of consecutive points (a chunk) among the nodes near
its bounding box. On a Morton (Z-order) curve a run that crosses one of the curve's jumps has a
box spanning the room and must search most nodes; the Hilbert curve has no jumps (consecutive
cells are face neighbours), so its runs stay compact. Measured on the fused 7-Scenes cloud and a
2000-node map, 256-point chunks (2026-12-15, commit 4c7f36e, the 2-core CPU VM): the nodes a chunk
must search, median / 90th / 99th percentile, 18 / 67 / 499 in Morton order and 12 / 35 / 215 in
Hilbert order. ``host_z_order`` is a plain Z-order in numpy, for the host's KD-tree queries.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxgng._util.sorting import sort_by_key

BITS = 10  # bits per axis: a 1024^3 grid over the points' bounding box


def spread_bits(x: jax.Array) -> jax.Array:
    """u32: the 10 low bits of ``x`` spread to every third bit (bit i -> bit 3i)."""
    x = x & np.uint32(0x3FF)
    x = (x | (x << 16)) & np.uint32(0x030000FF)
    x = (x | (x << 8)) & np.uint32(0x0300F00F)
    x = (x | (x << 4)) & np.uint32(0x030C30C3)
    return (x | (x << 2)) & np.uint32(0x09249249)


def grid_cells(xyz: jax.Array, valid: jax.Array | None = None) -> list[jax.Array]:
    """Three u32[N]: each point's cell on a 1024^3 grid spanning the (valid) points' box."""
    huge = jnp.float32(3e38)
    cells = []
    for k in range(3):  # one coordinate at a time: [N, 3] reductions do not vectorise on CPU
        column = xyz[:, k]
        low = jnp.min(column if valid is None else jnp.where(valid, column, huge))
        high = jnp.max(column if valid is None else jnp.where(valid, column, -huge))
        scale = (2**BITS - 1) / jnp.maximum(high - low, 1e-12)
        cells.append(jnp.clip((column - low) * scale, 0.0, 2**BITS - 1).astype(jnp.uint32))
    return cells


def hilbert_codes(cells: list[jax.Array], bits: int = BITS) -> jax.Array:
    """u32[N]: the ``3 bits``-bit Hilbert index of each cell (three u32[N] coordinates, each
    below ``2**bits``).

    Skilling's transform (AIP Conf. Proc. 707, 2004): undo the excess work level by level,
    Gray-code, then interleave the bits (x most significant in each level). Elementwise
    ``where`` and ``xor`` only, so XLA fuses it into one pass (about 50 ms for a million
    points on one core of the 2-core CPU VM: 2026-12-15, commit 4c7f36e). Consecutive codes are
    face-neighbouring cells (tested).
    """
    x = list(cells)
    q = 1 << (bits - 1)
    while q > 1:
        p = np.uint32(q - 1)
        for i in range(3):
            on = (x[i] & np.uint32(q)) != 0
            if i == 0:
                x[0] = jnp.where(on, x[0] ^ p, x[0])
            else:
                swap = (x[0] ^ x[i]) & p
                x[0], x[i] = jnp.where(on, x[0] ^ p, x[0] ^ swap), jnp.where(on, x[i], x[i] ^ swap)
        q >>= 1
    x[1] = x[1] ^ x[0]
    x[2] = x[2] ^ x[1]
    flip = jnp.zeros_like(x[0])
    q = 1 << (bits - 1)
    while q > 1:
        flip = jnp.where((x[2] & np.uint32(q)) != 0, flip ^ np.uint32(q - 1), flip)
        q >>= 1
    x = [c ^ flip for c in x]
    return (spread_bits(x[0]) << 2) | (spread_bits(x[1]) << 1) | spread_bits(x[2])


INVALID_CODE = 1 << 30  # above every Hilbert code: the invalid rows sort last


def order_codes(xyz: jax.Array, valid: jax.Array) -> jax.Array:
    """u32[N]: the key ``spatial_order`` sorts by, at most ``INVALID_CODE``: each valid row's
    Hilbert code on a grid spanning the valid rows' box, ``INVALID_CODE`` for the others.

    A fit sorts these on the host where it runs on CPU (``sorting.sort_pairs``).
    """
    code = hilbert_codes(grid_cells(xyz, valid))
    return jnp.where(valid, code, np.uint32(INVALID_CODE))


def spatial_order(xyz: jax.Array, valid: jax.Array) -> jax.Array:
    """i32[N]: the rows sorted by their Hilbert code (``order_codes``), the invalid rows last.

    The code has 10 bits per axis on a grid spanning the valid rows' bounding box; equal codes
    keep their row order, so the order is a function of the data. Traceable: a stable argsort
    (``sorting.sort_by_key``, a radix sort of one-array sorts on XLA:CPU).
    """
    return sort_by_key(order_codes(xyz, valid), None, INVALID_CODE)


def host_z_order(xyz, bits: int = BITS) -> np.ndarray:
    """i64[n]: an order of the points f[n, 3] along a Z-order (Morton) curve of their bounding box,
    in numpy on the host (``spatial_order`` is a compiled program, for the fits).

    For KD-tree queries (``geometry.query_in_order``), where a jump of the curve costs a few
    cache misses, not a wide box: neighbouring points come one after another, so the queries
    walk the same branches while they are in cache, 25-30 % faster for a 2 cm camera cloud
    than in the voxel grid's hash order (2026-12-24, commit 610f328, the 2-core CPU VM). A
    rigid move keeps neighbours neighbours, so the order of a view's points serves its moved
    copies too.
    """
    xyz = np.asarray(xyz, np.float64)
    if len(xyz) == 0:
        return np.zeros(0, np.int64)
    low = xyz.min(axis=0)
    extent = float(np.max(xyz.max(axis=0) - low))
    scale = ((1 << bits) - 1) / extent if extent > 0 else 0.0
    cells = np.floor((xyz - low) * scale).astype(np.uint64)
    key = np.zeros(len(xyz), np.uint64)
    for bit in range(bits):
        for axis in range(3):
            key |= ((cells[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(key, kind="stable")
