"""jaxgng._util.division: integer division through float32 against numpy's divmod."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxgng._util.division import EXACT_BELOW, divmod_rows, divmod_small


def test_divmod_small_matches_numpy_at_the_edges():
    rng = np.random.default_rng(0)
    top = EXACT_BELOW - 1
    divisors = [1, 2, 3, 7, 50, 21_748, 5_870, 1 << 23, top - 1, top]
    divide = jax.jit(divmod_small)
    for d in divisors:
        # multiples of d and their neighbours (where a rounded quotient is off by one), the
        # largest exact value, and random rows
        near = np.arange(0, top + 1, d, dtype=np.int64)[-2000:]
        x = np.concatenate([near, near - 1, near + 1, [0, top], rng.integers(0, top, 2000)])
        x = np.clip(x, 0, top).astype(np.int32)
        q, r = divide(jnp.asarray(x), jnp.int32(d))
        assert q.dtype == jnp.int32 and r.dtype == jnp.int32
        want_q, want_r = np.divmod(x, d)
        np.testing.assert_array_equal(np.asarray(q), want_q, err_msg=f"d={d}")
        np.testing.assert_array_equal(np.asarray(r), want_r, err_msg=f"d={d}")


def test_divmod_rows_of_every_row_and_a_traced_divisor():
    rows = jnp.arange(100_003, dtype=jnp.int32)
    for d in (1, 9, 2_000, 100_003, 200_000):
        q, r = jax.jit(divmod_rows)(rows, jnp.int32(d))
        want_q, want_r = np.divmod(np.arange(100_003), d)
        np.testing.assert_array_equal(np.asarray(q), want_q)
        np.testing.assert_array_equal(np.asarray(r), want_r)
