"""jaxgng._compile.buckets: the bucket rule, padding that never changes a map, no
recompiles inside a bucket, and count_compilations itself."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng._compile.buckets import bucket_length, count_compilations
from tests.helpers import ROOT, TINY, sheet


def test_bucket_length_is_the_next_quarter_step_of_an_octave():
    # Independent enumeration of the rule: every 2^k * {1, 1.25, 1.5, 1.75} that is an integer.
    lengths = sorted({int(q * 2**k) for k in range(2, 24) for q in (1, 1.25, 1.5, 1.75)})
    lengths = np.array(lengths)
    for n in list(range(1, 3000)) + [262_143, 262_144, 262_145, 307_200, 1_090_000]:
        want = int(lengths[np.searchsorted(lengths, n)])
        assert bucket_length(n) == want, n
        assert n <= want <= max(4, 1.25 * n)
    assert bucket_length(307_200) == 327_680  # a full 640 x 480 depth frame
    with pytest.raises(ValueError, match=">= 1"):
        bucket_length(0)
    with pytest.raises(TypeError, match="int"):
        bucket_length(3.5)


def test_padded_fit_equals_unpadded():
    points = sheet(0, 1100)
    assert bucket_length(len(points)) == 1280
    padded = jaxgng.fit(points, seed=3, config=TINY)
    exact = jaxgng.fit(points, seed=3, config=TINY, bucket=False)
    assert int(exact.n_active()) >= 3 * TINY.n_starts + 10  # it grew well past the 8 starts
    # Padding rows sit after the points in every batch and are never summed: bit for bit.
    for a, b in zip(jax.tree_util.tree_leaves(exact), jax.tree_util.tree_leaves(padded)):
        np.testing.assert_array_equal(a, b)


# Counted in a new process: any test run before in this one may have built some of a fit's
# programs (fit_batch runs each camera through fit's own programs, some programs depend on the
# cloud's length only), and jaxgng's stored programs keep theirs for the process's life.
COUNT_PER_BUCKET = """
import json, sys
import jaxgng
from jaxgng._compile.buckets import count_compilations
sys.path.insert(0, sys.argv[1])
from tests.helpers import TINY, sheet

counts = []
for seed, n in [(3, 1100), (1030, 1030), (1200, 1200), (1279, 1279), (1281, 1281), (1500, 1500),
                (1536, 1536)]:  # buckets 1280 (the first fit, then three), 1536 (three)
    with count_compilations() as counter:
        jaxgng.fit(sheet(seed, n), seed=0, config=TINY).weights.block_until_ready()
    counts.append(counter.count)
print(json.dumps(counts))
"""


def test_fits_of_many_sizes_compile_once_per_bucket():
    run = subprocess.run(
        [sys.executable, "-c", COUNT_PER_BUCKET, str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    first, *counts = json.loads(run.stdout.strip().splitlines()[-1])
    assert first > 0  # the counter sees compilations
    assert counts[3] > 0, counts  # a new bucket compiles ...
    assert counts[3] <= first, counts  # ... no more than the first fit did
    assert counts[:3] + counts[4:] == [0] * 5, counts  # and nothing else does


def test_a_program_read_from_the_persistent_cache_counts_once():
    """JAX reports a backend compile for a cache read too: it must not count twice."""
    step = jax.jit(lambda x: jnp.sin(x) * 3.0 + 0.4321)  # a program no other test builds
    x = jnp.arange(7, dtype=jnp.float32)
    with count_compilations() as first:
        step(x).block_until_ready()
    assert (first.count, first.loaded) == (1, 0)
    jax.clear_caches()  # the process forgets it; the persistent cache (when on) keeps it
    with count_compilations() as again:
        step(x).block_until_ready()
    cached = bool(jax.config.jax_compilation_cache_dir)
    assert (again.count, again.loaded) == (1, int(cached)), (again, cached)


def test_second_batch_in_the_same_bucket_compiles_nothing():
    first = [sheet(1, 1030), sheet(2, 1200), sheet(3, 1100)]
    second = [sheet(4, 1250), sheet(5, 1040), sheet(6, 1180)]  # D 1250 vs 1200: both 1280
    with count_compilations() as cold:
        one = jaxgng.fit_batch(*jaxgng.pad_clouds(first), seeds=[1, 2, 3], config=TINY)
    assert cold.count > 0
    with count_compilations() as warm:
        two = jaxgng.fit_batch(*jaxgng.pad_clouds(second), seeds=[4, 5, 6], config=TINY)
        two.weights.block_until_ready()
    assert warm.count == 0, f"{warm.count} programs compiled for a batch in the same bucket"
    for batch, clouds in ((one, first), (two, second)):
        for c, points in enumerate(clouds):
            nodes = jaxgng.export_graph(jaxgng.select(batch, c))[0]
            assert len(nodes) > 3 * TINY.n_starts
            assert jaxgng.quantization_error(points, nodes) < 0.2  # a 2 x 2 sheet is covered
