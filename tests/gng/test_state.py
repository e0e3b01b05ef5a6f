"""jaxgng.gng.state: the origin leaf through jit and vmap, and export_graph of a batch."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng.gng.learning import grow
from tests.helpers import SMALL, cloud, random_state


def test_an_origin_is_a_leaf_only_when_set_and_passes_through_jit_and_vmap():
    """GNGState.origin (a cloud far from the origin): None leaves the pytree of earlier versions
    (five leaves, the same programs); set, it rides through jit and vmap untouched."""
    state, _, _ = random_state(0, m=24, n_active=22)
    edges = np.asarray(state.edges) | np.eye(24, k=1, dtype=bool) | np.eye(24, k=-1, dtype=bool)
    act = np.asarray(state.active)
    state = dataclasses.replace(state, edges=jnp.asarray(edges & act[:, None] & act[None, :]))
    assert state.origin is None and len(jax.tree_util.tree_leaves(state)) == 5
    origin = jnp.asarray([5e5, 4.5e6, 100.0], jnp.float32)
    far = dataclasses.replace(state, origin=origin)
    cfg = dataclasses.replace(SMALL, max_nodes=24, growth_percentile=10.0)
    grow_jit = jax.jit(grow, static_argnames="cfg")
    grown, plain = grow_jit(far, cfg=cfg), grow_jit(state, cfg=cfg)
    np.testing.assert_array_equal(grown.origin, origin)
    np.testing.assert_array_equal(grown.weights, plain.weights)
    both = jax.vmap(functools.partial(grow, cfg=cfg))(
        jax.tree.map(lambda a: jnp.stack([a, a]), far)
    )
    np.testing.assert_array_equal(jaxgng.select(both, 1).origin, origin)
    nodes, near = jaxgng.export_graph(grown)[0], jaxgng.export_graph(plain)[0]
    assert nodes.dtype == np.float64 and near.dtype == np.float32
    np.testing.assert_array_equal(nodes[:, :3] - np.asarray(origin, np.float64), near[:, :3])


def test_export_graph_rejects_batched_state():
    # the three clouds of test_fit_batch_equals_fitting_each_cloud_alone: its program
    padded, valid = jaxgng.pad_clouds([cloud(5, n=3000), cloud(6, n=3600), cloud(7, n=3300)])
    batch = jaxgng.fit_batch(padded, valid, seeds=[10, 11, 12], config=SMALL)
    with pytest.raises(ValueError, match="select"):
        jaxgng.export_graph(batch)
