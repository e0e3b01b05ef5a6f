"""jaxgng.gng.winners: exact winners with ties, the node blocks and the block search
against the full one, and the Hilbert order (jaxgng._util.curves) they rely on."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgng._util.curves import hilbert_codes, spatial_order
from jaxgng.gng.winners import (
    NODE_BLOCK,
    node_blocks,
    two_nearest,
    two_nearest_block,
    two_nearest_indexed,
)


def reference_two_nearest(points, nodes, active):
    """A stable sort of the float32 squared distances: ties to the lower index."""
    d = ((points[:, None, :] - nodes[None, :, :]) ** 2).astype(np.float32)
    d = (d[..., 0] + d[..., 1]) + d[..., 2]  # the order squared_distances sums in
    d = np.where(active[None, :], d, np.inf)
    order = np.argsort(d, axis=1, kind="stable")
    return order[:, 0], order[:, 1]


@pytest.mark.parametrize("m", [2000, 4096])
def test_two_nearest_is_exact_with_ties_at_large_m(m):
    # Integer grid coordinates: many distances are exactly equal in float32.
    rng = np.random.default_rng(m)
    nodes = rng.integers(0, 12, (m, 3)).astype(np.float32)
    nodes[1::7] = nodes[::7][: len(nodes[1::7])]  # exact duplicates too
    active = rng.uniform(size=m) < 0.9
    points = rng.integers(0, 12, (300, 3)).astype(np.float32) + 0.5 * rng.integers(0, 2, (300, 3))
    s1, s2, d1 = jax.jit(two_nearest)(points, nodes, active)
    want1, want2 = reference_two_nearest(points, nodes, active)
    np.testing.assert_array_equal(s1, want1)
    np.testing.assert_array_equal(s2, want2)
    np.testing.assert_array_equal(d1, np.sum((points - nodes[want1]) ** 2, axis=1))


def tied_grid_case():
    """Nodes on a coarse integer grid with duplicates, points on a finer one: exact ties."""
    rng = np.random.default_rng(0)
    nodes = rng.integers(0, 40, (500, 3)).astype(np.float32) * 0.05
    nodes[250:300] = nodes[200:250]  # duplicated nodes: exact ties across the candidate cut
    active = rng.uniform(size=500) < 0.95
    points = rng.integers(0, 80, (32768, 3)).astype(np.float32) * 0.025
    valid = rng.uniform(size=32768) < 0.9
    order = np.asarray(spatial_order(jnp.asarray(points), jnp.asarray(valid)))
    return points[order], valid[order], jnp.asarray(nodes), jnp.asarray(active)


def test_node_blocks_hold_every_active_node_once_inside_its_box():
    _, _, nodes, active = tied_grid_case()
    blocks = jax.jit(node_blocks)(nodes, active)
    ids = np.asarray(blocks.ids)
    m = len(nodes)
    assert ids.shape == (-(-m // NODE_BLOCK), NODE_BLOCK)
    held = ids[ids < m].astype(int)
    np.testing.assert_array_equal(np.sort(held), np.flatnonzero(np.asarray(active)))
    for j in range(3):
        plane = np.asarray(blocks.planes[j])
        np.testing.assert_array_equal(plane[ids < m], np.asarray(nodes)[held, j])
        assert np.all(plane[ids == m] == 3e38)  # padding is infinitely far from every point
        low, high = np.asarray(blocks.low[j]), np.asarray(blocks.high[j])
        inside = ids < m
        assert np.all(np.where(inside, plane >= low[:, None], True))
        assert np.all(np.where(inside, plane <= high[:, None], True))


def test_block_search_equals_full_search_with_ties():
    points, valid, nodes, active = tied_grid_case()
    chunks, ok = points.reshape(-1, 32, 3), valid.reshape(-1, 32)
    planes = [chunks[:, :, j] for j in range(3)]
    blocks = node_blocks(nodes, active)
    search = jax.jit(two_nearest_indexed, static_argnames=("n_pick", "none"))
    near = search(planes, ok, blocks, n_pick=2, none=len(nodes))
    full = jax.jit(jax.vmap(lambda p: two_nearest(p, nodes, active)))(chunks)
    proved = np.asarray(near[3])
    assert 0 < proved.sum() < len(proved)  # both outcomes occur, so both are tested
    for got, want in zip(near[:3], full):
        np.testing.assert_array_equal(
            np.asarray(got)[proved][ok[proved]], np.asarray(want)[proved][ok[proved]]
        )


def test_chunked_search_equals_full_search_on_both_paths():
    points, valid, nodes, active = tied_grid_case()
    points[::4096] += 5.0  # far outliers: their chunks need the full search
    valid[-2048:] = False  # a padded tail: four steps hold no point
    # steps of 16 chunks of 32 points, as learn_rows searches them
    steps = points.reshape(-1, 16, 32, 3)
    ok = valid.reshape(-1, 16, 32)
    blocks = node_blocks(nodes, active)
    search = jax.jit(two_nearest_block, static_argnames="n_pick")
    full = jax.jit(jax.vmap(lambda p: two_nearest(p, nodes, active)))(points.reshape(-1, 32, 3))
    falls = []
    first_tier = jax.jit(two_nearest_indexed, static_argnames=("n_pick", "none"))
    for n_pick in (1, 2, 3):  # failed chunks are retried in 4 n_pick of the blocks
        found = [
            search([b[..., j] for j in range(3)], o, nodes, active, blocks, n_pick=n_pick)
            for b, o in zip(steps, ok)
        ]
        *got, fell_back = (np.concatenate([np.asarray(f[i]) for f in found]) for i in range(4))
        falls.append(int(np.sum(fell_back)))
        assert 0 < falls[-1] < len(fell_back), n_pick  # both paths are taken
        failed_first = sum(
            int(
                np.sum(
                    ~np.asarray(
                        first_tier(
                            [b[..., j] for j in range(3)], o, blocks, n_pick=n_pick, none=len(nodes)
                        )[3]
                    )
                )
            )
            for b, o in zip(steps, ok)
        )
        assert falls[-1] < failed_first, n_pick  # the retry proves some of the failed chunks
        mask = valid.reshape(-1, 32)
        for g, want in zip(got, full):
            np.testing.assert_array_equal(g[mask], np.asarray(want)[mask])
    assert falls[0] > falls[1] > falls[2], falls  # more candidates prove more chunks


def test_pooled_picks_never_prove_a_chunk_whose_near_blocks_were_left_out():
    """A step whose chunks but one sit in one spot picks from the pool of blocks nearest any of
    them. The other chunk then searches a pooled block P while a nearer block X, left out of
    the pool, lies within its bound: only P and X are that near, as many as it picked, but X
    holds its true winners, so it must not be proved. The retry (one chunk, all blocks) finds
    them."""
    from jaxgng.gng.winners import POOL_PICKS, _nearest_blocks

    # clusters of 8 equal nodes, one block each: 7 beside the spot, P between the spot and the
    # far chunk, X beyond the far chunk
    centres = [-0.02 * k for k in range(1, 8)] + [0.1, 0.9]
    nodes = np.repeat(np.array([[c, 0.5, 0.5] for c in centres]), 8, axis=0).astype(np.float32)
    nodes, active = jnp.asarray(nodes), jnp.ones(72, bool)
    blocks = node_blocks(nodes, active)
    cluster_of = np.asarray(blocks.ids).astype(int) // 8  # [block, entry]
    assert (cluster_of == cluster_of[:, :1]).all() and sorted(cluster_of[:, 0]) == list(range(9))
    rng = np.random.default_rng(0)
    box = rng.uniform(0, 0.02, (16, 32, 3)) * [1, 0.25, 0.25]
    corners = np.array([[0.0, 0.5, 0.5]] * 15 + [[0.6, 0.5, 0.5]])
    chunks = (corners[:, None, :] + box).astype(np.float32)
    planes, valid = [jnp.asarray(chunks[:, :, j]) for j in range(3)], jnp.ones((16, 32), bool)
    n_pick = 2
    s1, s2, d1, proved = jax.jit(two_nearest_indexed, static_argnames=("n_pick", "none"))(
        planes, valid, blocks, n_pick=n_pick, none=72
    )
    full = jax.jit(jax.vmap(lambda p: two_nearest(p, nodes, active)))(jnp.asarray(chunks))
    assert (np.asarray(s1[15]) // 8 == 7).all() and (np.asarray(full[0][15]) // 8 == 8).all()
    np.testing.assert_array_equal(np.asarray(proved), [True] * 15 + [False])
    # winners exactly; distances to within rounding (two programs may contract a multiply-add
    # differently: the fits' bit-for-bit tests compare whole fits, one program each)
    for got, want in zip((s1, s2), full):
        np.testing.assert_array_equal(np.asarray(got)[:15], np.asarray(want)[:15])
    np.testing.assert_allclose(np.asarray(d1)[:15], np.asarray(full[2])[:15], rtol=1e-6)
    # the picks came from the pool (no block touches a chunk's box), X not among them
    gaps = [
        jnp.maximum(
            blocks.low[j][None] - planes[j].max(1)[:, None],
            planes[j].min(1)[:, None] - blocks.high[j][None],
        )
        for j in range(3)
    ]
    to_block = sum(jnp.maximum(g, 0.0) ** 2 for g in gaps)
    assert not bool(jnp.any(to_block == 0.0)) and POOL_PICKS * n_pick < 9
    x_block = int(np.flatnonzero(cluster_of[:, 0] == 8)[0])
    assert x_block not in np.asarray(_nearest_blocks(to_block, n_pick))[15]
    found = jax.jit(two_nearest_block, static_argnames="n_pick")(
        planes, valid, nodes, active, blocks, n_pick=n_pick
    )
    for got, want in zip(found[:2], full):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    np.testing.assert_allclose(np.asarray(found[2]), np.asarray(full[2]), rtol=1e-6)


def test_block_search_with_fewer_than_two_active_nodes_is_not_proved():
    nodes = jnp.asarray(np.eye(3, dtype=np.float32))
    active = jnp.asarray([True, False, False])
    planes = [jnp.zeros((1, 4)) + j for j in range(3)]
    blocks = node_blocks(nodes, active)
    *_, proved = two_nearest_indexed(planes, jnp.ones((1, 4), bool), blocks, n_pick=1, none=3)
    assert not bool(proved[0])


def test_hilbert_codes_visit_face_neighbours_in_turn():
    grid = np.stack(np.meshgrid(*[np.arange(8, dtype=np.uint32)] * 3, indexing="ij"), -1)
    cells = grid.reshape(-1, 3)
    codes = np.asarray(hilbert_codes([jnp.asarray(cells[:, k]) for k in range(3)], bits=3))
    assert sorted(codes.tolist()) == list(range(512))  # a bijection onto 0 .. 511
    walk = cells[np.argsort(codes)].astype(int)
    np.testing.assert_array_equal(np.abs(np.diff(walk, axis=0)).sum(axis=1), 1)
