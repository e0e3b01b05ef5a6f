"""DBL-GNG (Siow et al., the authors' earlier distributed batch-learning GNG): full-batch epochs.

Table 2's row: distributed initialisation with more than two nodes, multiple nodes per epoch,
all data per epoch, matrix calculation. Each epoch learns the whole cloud as one batch
(``jaxgng.gng.learning.learn``, chunked so memory stays bounded), updates the network once and grows
it by the 85th-percentile rule; there is no multi-scale schedule and no region-balanced sampling
(what Fast MS-DBL-GNG adds on top).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxgng.baselines._common import Clock, check_points, check_time_limit, finish, resolve_key
from jaxgng.gng.config import GNGConfig
from jaxgng.gng.initialise import initialise
from jaxgng.gng.learning import grow, learn, update


@functools.partial(jax.jit, static_argnames="cfg")
def _start(points, key, cfg: GNGConfig):
    state, _, _ = initialise(points, jnp.ones((points.shape[0],), bool), key, cfg)
    return state


@functools.partial(jax.jit, static_argnames="cfg")
def _epoch(state, points, key, cfg: GNGConfig):
    acc = learn(state, points, jnp.ones((points.shape[0],), bool), cfg)
    state = update(state, acc, key, cfg)
    return grow(state, cfg)


def dbl_gng(
    points,
    *,
    seed: int | None = None,
    key: jax.Array | None = None,
    config: GNGConfig | None = None,
    max_epochs: int = 200,
    time_limit_s: float | None = None,
    return_info: bool = False,
):
    """DBL-GNG on one cloud, until the node count at the end of an epoch reaches M.

    Args:
      points: f32[D, 3] or f32[D, 6], as for ``jaxgng.fit``.
      seed: integer seed (default 0), or ``key``.
      key: a ``jax.random`` key.
      config: a ``GNGConfig`` (its ``max_nodes``, ``n_starts``, ``alpha``, ``beta``, ``delta``,
        ``rho``, ``growth_percentile``, ``prune_probability`` are used; the phase settings
        are not).
      max_epochs: upper bound on the full-batch epochs (``GNGConfig.max_epochs`` counts
        Fast MS-DBL-GNG epochs, which hold 12 updates each).
      time_limit_s: stop at the end of the first epoch that ends after this many seconds.
      return_info: also return a ``BaselineInfo``.

    Returns:
      A ``jaxgng.GNGState``; with ``return_info``, ``(state, info)``.
    """
    cfg = config if config is not None else GNGConfig()
    if not isinstance(cfg, GNGConfig):
        raise TypeError(f"config must be a jaxgng.GNGConfig; got {type(cfg).__name__}")
    if not isinstance(max_epochs, int) or isinstance(max_epochs, bool) or max_epochs < 1:
        raise ValueError(f"max_epochs must be a positive int; got {max_epochs!r}")
    limit = check_time_limit(time_limit_s)
    cloud = check_points(points, 3 * cfg.n_starts, "dbl_gng")
    key = resolve_key(seed, key)
    clock = Clock(limit)
    init_key, update_key = jax.random.split(key)
    points_j = jnp.asarray(cloud)
    state = _start(points_j, init_key, cfg)
    epoch = 0
    for epoch in range(1, max_epochs + 1):
        state = _epoch(state, points_j, jax.random.fold_in(update_key, epoch), cfg)
        if int(state.n_active()) >= cfg.max_nodes or clock.expired():
            break
    return finish(state, epoch, cfg.max_nodes, clock, return_info)
