"""Size buckets and compile counting.

``fit`` and ``fit_batch`` pad every cloud with masked rows up to ``bucket_length(D)``, the next
length of the form ``2^k * {1, 1.25, 1.5, 1.75}``, so clouds of different sizes in one bucket
share their compiled programs. Padding costs at most 25 % more rows (12 % on average) and never
changes a map: padded rows carry ``valid=False``, the regions take ``B = n_valid // n_starts``
valid points each, and the random tickets do not depend on the padded length
(docs/scale.md). ``count_compilations`` counts the programs a block of code builds.
"""

from __future__ import annotations

import contextlib
import dataclasses

import jax
import numpy as np

# Bucket lengths are 2^k times these quarters: 4 steps per octave, at most 25 % padding.
BUCKET_QUARTERS = (4, 5, 6, 7)


_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


_CACHE_READ_EVENT = "/jax/compilation_cache/cache_retrieval_time_sec"  # a persistent-cache hit


def bucket_length(n_points: int) -> int:
    """The padded length of a cloud of ``n_points`` rows: the smallest ``2^k * q / 4 >= n_points``.

    ``q`` is one of 4, 5, 6, 7 (so lengths run 4, 5, 6, 7, 8, 10, 12, 14, 16, 20, ...,
    262144, 327680, 393216, 458752, 524288, ...). Clouds whose lengths round up to the same
    bucket share their compiled programs.

    Raises:
      TypeError: ``n_points`` is not an int.
      ValueError: ``n_points < 1``.
    """
    if not isinstance(n_points, (int, np.integer)) or isinstance(n_points, bool):
        raise TypeError(f"n_points must be an int; got {type(n_points).__name__}")
    n_points = int(n_points)
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1; got {n_points}")
    octave = 1
    while True:
        for quarter in BUCKET_QUARTERS:
            if quarter * octave >= n_points:
                return quarter * octave
        octave *= 2


@dataclasses.dataclass
class CompileCount:
    """The XLA programs a process built inside ``count_compilations``.

    ``count`` is every program the process did not already hold in memory: compiled or read
    from the persistent compilation cache (``loaded`` of them); ``seconds`` is XLA's time for
    them all. Counting both makes "compiles nothing" mean the same with the cache on or off.
    """

    count: int = 0
    loaded: int = 0
    seconds: float = 0.0


@contextlib.contextmanager
def count_compilations():
    """Count the programs built in a ``with`` block (a ``jax.monitoring`` listener).

    Yields:
      A ``CompileCount`` whose fields grow as programs are compiled or read from the
      persistent cache; programs found in JAX's in-memory cache are not counted.
    """
    counter = CompileCount()

    def listen(event, duration, **_):
        # JAX reports a backend compile for a program read from the persistent cache too (with
        # a cache-read event beside it): one program each, the reads counted apart.
        if event == _COMPILE_EVENT:
            counter.count += 1
            counter.seconds += float(duration)
        elif event == _CACHE_READ_EVENT:
            counter.loaded += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield counter
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
