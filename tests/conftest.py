"""Strict promotion everywhere, and the shared data folder (fail, not skip, under CI)."""

import os

import jax
import pytest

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
