"""Fast MS-BL-GNG (Fernando et al.): one mini-batch per scale, add-if-silent, final full batch.

Table 2's row: three random initial nodes, a node whenever the add-if-silent condition is met
(checked every iteration, on top of MS-BL-GNG's one node per mini-batch), one mini-batch per
scale, batches learned one by one. The cloud is permuted once; scale ``l`` = 1..L-1 learns one
fresh slice of ``D / 2^(L - l)`` points, iteration after iteration (``ms_bl.learn_batch`` with
``add_if_silent``), until the node count reaches the scale's target (the phase advances on the
node count, as Fernando et al. do); the final phase learns the full batch until the count is M,
then ``final_iterations`` more full-batch iterations let the network converge.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxgng.baselines._common import (
    Clock,
    check_points,
    check_time_limit,
    finish,
    random_rows,
    resolve_key,
)
from jaxgng.baselines.ms_bl import BatchGNGConfig, check_config, initial_carry, learn_batch_jit


def fast_ms_bl_gng(
    points,
    *,
    seed: int | None = None,
    key: jax.Array | None = None,
    config: BatchGNGConfig | None = None,
    time_limit_s: float | None = None,
    return_info: bool = False,
):
    """Fast MS-BL-GNG on one cloud.

    Args:
      points: f32[D, 3] or f32[D, 6], as for ``jaxgng.fit``.
      seed: integer seed (default 0), or ``key``.
      key: a ``jax.random`` key.
      config: a ``BatchGNGConfig`` (``silent_factor`` and ``final_iterations`` are this
        method's; a scale stops after ``max_passes * 2^l`` iterations even if growth stalls).
      time_limit_s: stop after the first iteration that ends after this many seconds.
      return_info: also return a ``BaselineInfo`` (``epochs`` counts iterations, i.e.
        mini-batches learned, the full batch included).

    Returns:
      A ``jaxgng.GNGState``; with ``return_info``, ``(state, info)``.
    """
    cfg = check_config(config, BatchGNGConfig)
    limit = check_time_limit(time_limit_s)
    cloud = check_points(points, 2 ** (cfg.n_scales - 1) * 3, "fast_ms_bl_gng")
    clock = Clock(limit)
    key = resolve_key(seed, key)
    init_key, order_key = jax.random.split(key)
    points_j = jnp.asarray(cloud)
    carry = initial_carry(points_j, random_rows(init_key, len(cloud), 3), cfg.max_nodes)
    shuffled = points_j[jax.random.permutation(order_key, len(cloud))]
    targets = cfg.scale_targets()[: cfg.n_scales - 1] + [cfg.max_nodes]
    iterations, start = 0, 0
    for scale, target in enumerate(targets, start=1):
        if scale < cfg.n_scales:
            size = len(cloud) // 2 ** (cfg.n_scales - scale)
            batch, start = shuffled[start : start + size], start + size  # disjoint slices
        else:
            batch = points_j
        extra = cfg.final_iterations if scale == cfg.n_scales else 0
        for _ in range(cfg.max_passes * 2**scale):
            carry = learn_batch_jit(carry, batch, cfg, add_if_silent=True)
            iterations += 1
            grown = int(jnp.sum(carry.active)) >= target  # also waits for the work (clock)
            if clock.expired():
                return finish(carry.to_state(), iterations, cfg.max_nodes, clock, return_info)
            if grown:
                if extra == 0:
                    break
                extra -= 1
    return finish(carry.to_state(), iterations, cfg.max_nodes, clock, return_info)
