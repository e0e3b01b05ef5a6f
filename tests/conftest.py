"""Strict promotion everywhere, no persistent compilation cache, and the shared data folder
(fail, not skip, under CI)."""

import os

# Tests count compilations, so they run without the persistent cache (and leave the user's
# cache alone); tests of the cache itself start processes with their own JAXGNG_CACHE_DIR.
os.environ["JAXGNG_CACHE_DIR"] = "off"

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(scope="session")
def data_dir():
    from jaxgng.data import data_dir as find

    found = find()
    if found is None:
        message = "shared test data missing: set JAXGNG_DATA to the shared data folder"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return found
