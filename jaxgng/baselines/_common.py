"""What every baseline shares: input checks, seeds, the run record, the edge-age state."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxgng._util import checks
from jaxgng.gng.state import GNGState

NO_EDGE = -1  # entry of an edge-age matrix where there is no edge


@dataclasses.dataclass(frozen=True)
class BaselineInfo:
    """What a baseline run did (for benchmarks; not needed to use the map).

    Attributes:
      epochs: passes over the data (or over the method's phases) that ran.
      nodes: final node count.
      reached_capacity: whether the final count reached ``max_nodes``.
      stopped_by_time: True when ``time_limit_s`` ended the run before the node target.
      seconds: wall-clock seconds of the run, compilation included.
    """

    epochs: int
    nodes: int
    reached_capacity: bool
    stopped_by_time: bool
    seconds: float


def check_points(points, needed: int, method: str) -> np.ndarray:
    """f32[D, F] C-contiguous: the checks of ``jaxgng.fit`` with this method's own minimum size.

    Raises:
      TypeError: not a float array.
      ValueError: wrong shape, colours outside [0, 1], fewer than ``needed`` finite rows.
    """
    cloud = checks.check_points(points, "points", min_points=0)
    if len(cloud) < needed:
        raise ValueError(
            f"{method}: {len(cloud)} finite points; it needs at least {needed} "
            "(give more points or a smaller max_nodes / n_starts)"
        )
    return cloud


def resolve_key(seed, key) -> jax.Array:
    """A jax key from an integer seed (default 0) or a key, as ``jaxgng.fit`` takes them."""
    if seed is not None and key is not None:
        raise ValueError("give seed or key, not both")
    if key is not None:
        key = jnp.asarray(key)
        if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) and key.shape == ():
            return key
        if key.dtype == jnp.uint32 and key.shape == (2,):
            return jax.random.wrap_key_data(key)
        raise TypeError("key must be one jax.random.key (or a legacy PRNGKey)")
    seed = 0 if seed is None else seed
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise TypeError(f"seed must be an int; got {type(seed).__name__}")
    return jax.random.key(int(seed))


def check_time_limit(time_limit_s) -> float | None:
    if time_limit_s is None:
        return None
    if isinstance(time_limit_s, bool) or not isinstance(time_limit_s, (int, float)):
        raise TypeError(f"time_limit_s must be a number of seconds or None; got {time_limit_s!r}")
    if not time_limit_s >= 0:
        raise ValueError(f"time_limit_s must be >= 0 seconds; got {time_limit_s!r}")
    return float(time_limit_s)


class Clock:
    """Stops a run at the end of the first epoch that ends after ``limit`` seconds."""

    def __init__(self, limit: float | None):
        self.limit = limit
        self.start = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def expired(self) -> bool:
        return self.limit is not None and self.elapsed() >= self.limit


def finish(state: GNGState, epochs: int, max_nodes: int, clock: Clock, return_info: bool):
    jax.block_until_ready(state)
    if not return_info:
        return state
    nodes = int(state.n_active())
    info = BaselineInfo(
        epochs=epochs,
        nodes=nodes,
        reached_capacity=nodes >= max_nodes,
        stopped_by_time=nodes < max_nodes and clock.expired(),
        seconds=clock.elapsed(),
    )
    return state, info


def as_state(weights, error, active, age) -> GNGState:
    """A ``GNGState`` (the library's conventions) from a baseline's arrays.

    ``age`` is i32[M, M] holding ``NO_EDGE`` where there is no edge; free slots are zeroed so that
    they hold finite values and touch no edge.
    """
    edges = (age != NO_EDGE) & active[:, None] & active[None, :]
    edges = edges & ~jnp.eye(active.shape[0], dtype=bool)
    return GNGState(
        weights=jnp.where(active[:, None], weights, 0.0),
        error=jnp.where(active, error, 0.0),
        active=active,
        edges=edges,
        fresh=jnp.zeros_like(active),
    )


def check_positive_int(name: str, value) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be a positive int; got {value!r}")


def check_unit(name: str, value, *, open_low: bool = False) -> None:
    value_f = float(value)
    if not (0.0 < value_f <= 1.0 if open_low else 0.0 <= value_f <= 1.0):
        interval = "(0, 1]" if open_low else "[0, 1]"
        raise ValueError(f"{name} must lie in {interval}; got {value!r}")


def check_capacity(max_nodes: int) -> None:
    check_positive_int("max_nodes", max_nodes)
    if max_nodes < 3:
        raise ValueError(f"max_nodes must be at least 3; got {max_nodes}")
    if max_nodes > 2048:
        # The winner search (jaxgng.gng.winners.two_nearest) packs the index in 11 bits.
        raise ValueError(f"max_nodes must be at most 2048; got {max_nodes}")


def random_rows(key, n_points: int, count: int) -> jax.Array:
    """i32[count] distinct random row indices."""
    return jax.random.choice(key, n_points, (count,), replace=False).astype(jnp.int32)
