"""jaxgng._util.sorting: the sort of a fit's index arrays, in a program and on the host, against
numpy's lexsort: by key, then by value; stable argsorts; packed u32 words and wider keys; a
batch of rows; the same answer from the host and from the device path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgng._util import sorting
from jaxgng._util.sorting import sort_by_key, sort_pairs

# 9: key and value packed in one u32 word; 2^30: the cloud's Hilbert keys, which need a radix
# sort in a program and u64 words on the host
LARGEST = [9, 2**30]


def _case(largest_key, shape=(5000,), seed=7):
    rng = np.random.default_rng(seed)
    n = shape[-1]
    values = np.stack([rng.permutation(n) for _ in range(int(np.prod(shape[:-1])))])
    values = values.reshape(shape).astype(np.int32)
    # few distinct keys, so that ties are everywhere, and the largest key itself
    keys = rng.choice([0, 1, largest_key // 2, largest_key], size=shape).astype(np.uint32)
    return keys, values


def _reference(keys, values):
    """numpy's lexsort per row: by key, ties by value."""
    keys, values = keys.reshape(-1, keys.shape[-1]), values.reshape(-1, values.shape[-1])
    rows = [v[np.lexsort((v, k))] for k, v in zip(keys, values)]
    return np.stack(rows)


@pytest.mark.parametrize("largest_key", LARGEST)
def test_sort_by_key_orders_by_key_then_value(largest_key):
    keys, values = _case(largest_key)
    got = np.asarray(jax.jit(sort_by_key, static_argnums=2)(keys, values, largest_key))
    np.testing.assert_array_equal(got, _reference(keys, values)[0])


@pytest.mark.parametrize("largest_key", LARGEST)
def test_without_values_it_is_a_stable_argsort(largest_key):
    keys, _ = _case(largest_key, seed=3)
    expected = np.argsort(keys, kind="stable")
    np.testing.assert_array_equal(sort_by_key(jnp.asarray(keys), None, largest_key), expected)
    got = sort_pairs(jnp.asarray(keys), None, largest_key)
    assert got.dtype == jnp.int32 and got.shape == keys.shape
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("largest_key", LARGEST)
def test_host_and_device_give_the_same_rows_for_a_batch(largest_key, monkeypatch):
    keys, values = _case(largest_key, shape=(3, 2049))
    keys_j, values_j = jnp.asarray(keys), jnp.asarray(values)
    host = sort_pairs(keys_j, values_j, largest_key)
    assert isinstance(host, jax.Array) and host.sharding == keys_j.sharding
    monkeypatch.setattr(sorting, "_on_host", lambda x: False)  # as on an accelerator
    device = sort_pairs(keys_j, values_j, largest_key)
    np.testing.assert_array_equal(host, _reference(keys, values))
    np.testing.assert_array_equal(device, host)


def test_only_concrete_cpu_arrays_are_sorted_on_the_host():
    keys = jnp.arange(8, dtype=jnp.uint32)
    assert sorting._on_host(keys)
    assert not sorting._on_host(np.arange(8, dtype=np.uint32))  # numpy input: not a device array
    seen = []
    jax.jit(lambda k: seen.append(sorting._on_host(k)) or k)(keys)
    assert seen == [False]  # a tracer


def test_a_single_entry_and_the_limit():
    one = jnp.zeros(1, jnp.uint32)
    np.testing.assert_array_equal(sort_pairs(one, None, 2**30), [0])
    np.testing.assert_array_equal(sort_by_key(one, None, 2**30), [0])
    with pytest.raises(ValueError, match="at most 2\\*\\*31"):
        jax.eval_shape(
            lambda k: sort_by_key(k, None, 5), jax.ShapeDtypeStruct((2**31 + 1,), jnp.uint32)
        )
