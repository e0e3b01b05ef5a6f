"""Strict promotion everywhere, one compilation cache per test run, and the shared data folder
(fail, not skip, under CI)."""

import os
import shutil
import tempfile

# One persistent compilation cache for the whole run, fresh each run, as a user's machine has
# one: the two xdist workers and the processes the tests start (the CLI's, the distributed
# fit's) then compile each program once instead of once per process, which was most of the
# suite's time. The first process to load this file (the xdist controller, or plain pytest)
# makes the folder; the workers it starts inherit the variable, and the controller removes the
# folder at the end. ``count_compilations`` counts programs read from the cache as well as
# compiled ones, so the tests that count programs mean the same with it; tests of the cache
# itself start processes with their own JAXGNG_CACHE_DIR.
_RUN_CACHE = "JAXGNG_TEST_RUN_CACHE"
if _RUN_CACHE not in os.environ:
    os.environ[_RUN_CACHE] = tempfile.mkdtemp(prefix="jaxgng-test-cache-")
    _OWNS_RUN_CACHE = True
else:
    _OWNS_RUN_CACHE = False
os.environ["JAXGNG_CACHE_DIR"] = os.environ[_RUN_CACHE]

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(scope="session")
def data_dir():
    from jaxgng._util.data import data_dir as find

    found = find()
    if found is None:
        message = "shared test data missing: set JAXGNG_DATA to the shared data folder"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return found


def pytest_sessionfinish(session):
    if _OWNS_RUN_CACHE:
        shutil.rmtree(os.environ[_RUN_CACHE], ignore_errors=True)
