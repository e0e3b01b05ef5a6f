"""jaxgng._util.threefry: numpy's threefry draws equal jax.random's, bit for bit, for one key
and for batches of keys, and it says which keys it cannot reproduce."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgng._util import threefry

SEEDS = [0, 1, 21, 12345, 2**31 - 1, 2**31, 2**32 - 1]


def _words(key):
    return threefry.key_words(key)


def _data(key):
    return np.asarray(jax.random.key_data(key))


@pytest.mark.parametrize("seed", SEEDS)
def test_fold_in_split_bits_uniform_match_jax_random(seed):
    key = jax.random.key(seed)
    words = _words(key)
    for data in [0, 1, 7, 2**31 + 3, 2**32 - 1]:
        got = np.stack(threefry.fold_in(words, np.uint32(data)), -1)
        np.testing.assert_array_equal(got, _data(jax.random.fold_in(key, data)))
    for num in [2, 3, 5]:
        got = np.stack([np.stack(k, -1) for k in threefry.split(words, num)])
        np.testing.assert_array_equal(got, _data(jax.random.split(key, num)))
    for shape in [(), (1,), (5,), (50, 4), (3, 2, 7)]:
        got = threefry.bits(words, shape)
        assert got.dtype == np.uint32 and got.shape == shape
        np.testing.assert_array_equal(got, jax.random.bits(key, shape, jnp.uint32))
    got = threefry.uniform(words)
    assert got.dtype == np.float32 and got == jax.random.uniform(key)


def test_a_batch_of_keys_draws_what_each_key_draws():
    keys = jnp.stack([jax.random.key(s) for s in SEEDS])
    words = _words(keys)
    np.testing.assert_array_equal(
        threefry.bits(words, (4, 3)), jax.vmap(lambda k: jax.random.bits(k, (4, 3)))(keys)
    )
    np.testing.assert_array_equal(threefry.uniform(words), jax.vmap(jax.random.uniform)(keys))
    steps = np.arange(6, dtype=np.uint32).reshape(2, 3)
    folded = threefry.fold_in(tuple(w[:, None, None] for w in words), steps)
    want = jax.vmap(lambda k: jax.vmap(jax.vmap(lambda s: jax.random.fold_in(k, s)))(steps))(keys)
    np.testing.assert_array_equal(np.stack(folded, -1), jax.random.key_data(want))


def test_usable_only_for_threefry_keys_read_whole():
    assert threefry.usable(jax.random.key(0))
    assert threefry.usable(jnp.stack([jax.random.key(1), jax.random.key(2)]))
    assert not threefry.usable(jax.random.key(0, impl="rbg"))
    assert not threefry.usable(np.zeros(2, np.uint32))  # raw key data: not a typed key
    seen = []
    jax.jit(lambda k: seen.append(threefry.usable(k)) or k)(jax.random.key(0))
    assert seen == [False]  # a tracer
