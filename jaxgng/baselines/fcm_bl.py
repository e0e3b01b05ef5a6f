"""FCM-BL-GNG: fuzzy c-means batch-learning GNG, one node per epoch.

Table 2's row: more than two random initial nodes, one node per epoch, all data per epoch,
batches learned one by one (here: blocks of ``chunk_size`` points in a ``lax.scan``). An epoch:

1. the fuzzy c-means membership of every active node to every point,
   ``u_ij = 1 / sum_k (d_ij / d_ik)^(2 / (m - 1))`` (``d`` Euclidean by position, ``m`` the
   fuzzifier);
2. every active node goes to its fuzzy centroid ``sum_i u_ij^m x_i / sum_i u_ij^m``;
3. the edges are the epoch's winner / second-winner pairs (competitive Hebbian learning on the
   whole batch), nodes no point chose lose their edges and are removed (never below two);
4. each node's error is the sum of squared distances of the points it won this epoch;
5. one node is inserted between the node of highest error and its neighbour of highest error.

Reaching 2000 nodes takes about 2000 passes over the cloud (the paper reports 11,662 s): use
``time_limit_s`` and read the node count in the info.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax import lax

from jaxgng.baselines._common import (
    NO_EDGE,
    Clock,
    as_state,
    check_capacity,
    check_points,
    check_positive_int,
    check_time_limit,
    check_unit,
    finish,
    random_rows,
    resolve_key,
)
from jaxgng.baselines.ms_bl import check_config, pad_batch
from jaxgng.gng.winners import squared_distances


@dataclasses.dataclass(frozen=True)
class FCMBLGNGConfig:
    """Parameters of FCM-BL-GNG.

    Attributes:
      max_nodes: M; the run stops at the end of the epoch that reaches it.
      n_initial: random initial nodes (the method starts with more than two).
      fuzzifier: m > 1 of fuzzy c-means (2 is the usual value).
      alpha: error reduction of ``q`` and ``f`` at an insertion (their errors are recomputed
        next epoch, so this only matters for the new node's starting error).
      max_epochs: upper bound on the epochs (default: enough for one node per epoch to M).
      chunk_size: points per block (memory is ``chunk_size x M`` floats).
    """

    max_nodes: int = 2000
    n_initial: int = 10
    fuzzifier: float = 2.0
    alpha: float = 0.5
    max_epochs: int = 4000
    chunk_size: int = 1024

    def __post_init__(self):
        check_capacity(self.max_nodes)
        for name in ("n_initial", "max_epochs", "chunk_size"):
            check_positive_int(f"FCMBLGNGConfig.{name}", getattr(self, name))
        if not 3 <= self.n_initial <= self.max_nodes:
            raise ValueError(
                f"FCMBLGNGConfig.n_initial must lie in [3, max_nodes]; got {self.n_initial}"
            )
        if not float(self.fuzzifier) > 1.0:
            raise ValueError(f"FCMBLGNGConfig.fuzzifier must be > 1; got {self.fuzzifier}")
        check_unit("FCMBLGNGConfig.alpha", self.alpha)


def _memberships(block, weights, active, fuzzifier: float):
    """(f32[C, M] u, f32[C, M] d^2): FCM memberships of each active node to each point."""
    d2 = jnp.maximum(squared_distances(block[:, :3], weights[:, :3]), 0.0)
    d2 = jnp.where(active[None, :], d2, jnp.inf)
    nearest = jnp.min(d2, axis=1, keepdims=True)
    # Ratios to the nearest node keep the powers in range; a point on a node gives it u = 1.
    tiny = jnp.float32(1e-20)
    ratio = (nearest + tiny) / (d2 + tiny)
    power = ratio ** jnp.float32(1.0 / (fuzzifier - 1.0))
    u = power / jnp.sum(power, axis=1, keepdims=True)
    return u, d2


@functools.partial(jax.jit, static_argnames="cfg")
def _epoch(weights, error, active, age, points, cfg: FCMBLGNGConfig):
    m = cfg.max_nodes
    blocks, valid = pad_batch(points, cfg.chunk_size)

    def step(sums, block_valid):
        block, ok = block_valid
        u, d2 = _memberships(block, weights, active, cfg.fuzzifier)
        um = jnp.where(ok[:, None], u ** jnp.float32(cfg.fuzzifier), 0.0)
        s1 = jnp.argmin(d2, axis=1).astype(jnp.int32)
        d2_other = d2.at[jnp.arange(d2.shape[0]), s1].set(jnp.inf)
        s2 = jnp.argmin(d2_other, axis=1).astype(jnp.int32)
        s2 = jnp.where(ok & jnp.isfinite(jnp.min(d2_other, axis=1)), s2, m)
        d1 = jnp.where(ok, jnp.min(d2, axis=1), 0.0)
        top, bottom, err = sums
        top = top + um.T @ block
        bottom = bottom + jnp.sum(um, axis=0)
        err = err + jax.ops.segment_sum(d1, s1, num_segments=m)
        return (top, bottom, err), (s1, s2)

    zeros = (jnp.zeros_like(weights), jnp.zeros((m,), jnp.float32), jnp.zeros((m,), jnp.float32))
    (top, bottom, err), (s1, s2) = lax.scan(step, zeros, (blocks, valid))
    s1, s2 = s1.reshape(-1), s2.reshape(-1)
    moved = active & (bottom > 0)
    weights = jnp.where(moved[:, None], top / jnp.maximum(bottom, 1e-30)[:, None], weights)

    pair = jnp.zeros((m + 1, m + 1), bool).at[s1, s2].set(True)[:m, :m]
    pair = (pair | pair.T) & ~jnp.eye(m, dtype=bool)
    linked = pair.any(axis=1)
    keep = active & (linked | (jnp.sum(active & linked) < 2))
    edge = pair & keep[:, None] & keep[None, :]
    error = jnp.where(keep, err, 0.0)

    # One insertion: halfway between q (highest error) and its neighbour f of highest error.
    q = jnp.argmax(jnp.where(keep, error, -jnp.inf))
    f = jnp.argmax(jnp.where(edge[q], error, -jnp.inf))
    r = jnp.argmin(keep)
    grow = edge[q].any() & ~keep.all()
    new_edge = edge.at[q, f].set(False).at[f, q].set(False)
    new_edge = new_edge.at[q, r].set(True).at[r, q].set(True).at[f, r].set(True).at[r, f].set(True)
    new_error = error.at[q].multiply(cfg.alpha).at[f].multiply(cfg.alpha)
    new_error = new_error.at[r].set(new_error[q])
    edge = jnp.where(grow, new_edge, edge)
    error = jnp.where(grow, new_error, error)
    weights = jnp.where(grow, weights.at[r].set(0.5 * (weights[q] + weights[f])), weights)
    active = jnp.where(grow, keep.at[r].set(True), keep)
    age = jnp.where(edge, 0, NO_EDGE).astype(age.dtype)
    return weights, error, active, age


def fcm_bl_gng(
    points,
    *,
    seed: int | None = None,
    key: jax.Array | None = None,
    config: FCMBLGNGConfig | None = None,
    time_limit_s: float | None = None,
    return_info: bool = False,
):
    """FCM-BL-GNG on one cloud, one node per epoch until M (or ``time_limit_s``).

    Args:
      points: f32[D, 3] or f32[D, 6], as for ``jaxgng.fit``.
      seed: integer seed (default 0), or ``key``.
      key: a ``jax.random`` key.
      config: a ``FCMBLGNGConfig``.
      time_limit_s: stop at the end of the first epoch that ends after this many seconds
        (at 2000 nodes and tens of thousands of points, expect to need it).
      return_info: also return a ``BaselineInfo``; its ``nodes`` and ``stopped_by_time`` say
        how far a time-limited run got.

    Returns:
      A ``jaxgng.GNGState``; with ``return_info``, ``(state, info)``.
    """
    cfg = check_config(config, FCMBLGNGConfig)
    limit = check_time_limit(time_limit_s)
    cloud = check_points(points, 2 * cfg.n_initial, "fcm_bl_gng")
    clock = Clock(limit)
    key = resolve_key(seed, key)
    points_j = jnp.asarray(cloud)
    m, n = cfg.max_nodes, cfg.n_initial
    rows = random_rows(key, len(cloud), n)
    weights = jnp.zeros((m, cloud.shape[1]), jnp.float32).at[:n].set(points_j[rows])
    error = jnp.zeros((m,), jnp.float32)
    active = jnp.arange(m) < n
    age = jnp.full((m, m), NO_EDGE, jnp.int32)
    epoch = 0
    while epoch < cfg.max_epochs:
        epoch += 1
        weights, error, active, age = _epoch(weights, error, active, age, points_j, cfg)
        if int(jnp.sum(active)) >= m or clock.expired():
            break
    return finish(as_state(weights, error, active, age), epoch, m, clock, return_info)
