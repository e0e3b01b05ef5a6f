"""MS-BL-GNG (Iwasa et al.): multi-scale batch-learning GNG, one node per mini-batch.

Table 2's row: two random initial nodes, one node per mini-batch, all data per scale, batches
learned one by one. Scale ``l`` of ``L`` cuts a fresh random permutation of the cloud into
``2^(L - l)`` mini-batches of ``D / 2^(L - l)`` points; a mini-batch is one BL-GNG iteration
(:func:`learn_batch`: winners of every point at once, the moves of the batch averaged per node,
edge ageing, one insertion); a scale repeats whole passes over the data until the node count
reaches the scale's target, then the next, larger scale starts.

:func:`learn_batch`, :class:`BatchCarry` and :class:`BatchGNGConfig` are shared with
Fast MS-BL-GNG (``jaxgng.baselines.fast_ms_bl``), which learns the same iteration on other data.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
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
from jaxgng.gng.winners import squared_distances, two_nearest


@dataclasses.dataclass(frozen=True)
class BatchGNGConfig:
    """Parameters of the BL-GNG iteration and the multi-scale schedule (MS-BL, Fast MS-BL).

    Attributes:
      max_nodes: M; insertion stops there.
      n_scales: L, the number of scales; scale ``l`` learns mini-batches of ``D / 2^(L - l)``.
      eps_winner: step of a winner towards the mean of the points it won in a mini-batch.
      eps_neighbour: step of the winner's neighbours towards the mean of those points.
      max_age: an edge older than this many mini-batches (counted when an end wins) is removed.
      alpha: error reduction of ``q`` and ``f`` at an insertion.
      decay: factor every error is multiplied by after each mini-batch.
      silent_factor: Fast MS-BL-GNG only: a point is "silent" (outside every node's receptive
        field) when its winner lies farther than this times the mean edge length; 0.5 is half
        an edge, where the Voronoi border between two neighbours lies.
      final_iterations: Fast MS-BL-GNG only: full-batch iterations after the node count reached M.
      max_passes: bound on the passes (MS-BL) or iterations / 2^l (Fast MS-BL) of one scale,
        so a scale whose growth stalls cannot loop forever.
      chunk_size: points per winner search block (memory is ``chunk_size x M`` floats).
    """

    max_nodes: int = 2000
    n_scales: int = 6
    eps_winner: float = 0.5
    eps_neighbour: float = 0.01
    max_age: int = 50
    alpha: float = 0.5
    decay: float = 0.5
    silent_factor: float = 0.5
    final_iterations: int = 3
    max_passes: int = 200
    chunk_size: int = 1024

    def __post_init__(self):
        check_capacity(self.max_nodes)
        for name in ("n_scales", "max_age", "final_iterations", "max_passes", "chunk_size"):
            check_positive_int(f"BatchGNGConfig.{name}", getattr(self, name))
        for name in ("eps_winner", "eps_neighbour", "alpha", "decay"):
            check_unit(f"BatchGNGConfig.{name}", getattr(self, name))
        if not float(self.silent_factor) > 0:
            raise ValueError(f"BatchGNGConfig.silent_factor must be > 0; got {self.silent_factor}")

    def scale_targets(self) -> list[int]:
        """Node count at which scale ``l`` = 1..L ends: ``M (1 - 2^-l) / (1 - 2^-L)``.

        Half the nodes come at the smallest scale and each larger scale adds half as many as the
        one before, so the costly full-data scales mostly fine-tune (the paper: "more nodes are
        added at the beginning, and finally the topological map is fine-tuned").
        """
        top = 1.0 - 2.0**-self.n_scales
        return [
            min(self.max_nodes, int(np.ceil(self.max_nodes * (1 - 2.0**-l) / top)))
            for l in range(1, self.n_scales + 1)  # noqa: E741
        ]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BatchCarry:
    """The network between mini-batches.

    Attributes:
      weights: f32[M, F]; error: f32[M]; active: bool[M];
      age: i32[M, M], symmetric, ``NO_EDGE`` where there is no edge.
    """

    weights: jax.Array
    error: jax.Array
    active: jax.Array
    age: jax.Array

    def to_state(self):
        return as_state(self.weights, self.error, self.active, self.age)


def initial_carry(points: jax.Array, rows: jax.Array, max_nodes: int) -> BatchCarry:
    """Nodes at ``points[rows]`` (no edges yet), in slots ``0..len(rows)-1`` of capacity M."""
    n, features = rows.shape[0], points.shape[1]
    weights = jnp.zeros((max_nodes, features), jnp.float32).at[:n].set(points[rows])
    active = jnp.arange(max_nodes) < n
    age = jnp.full((max_nodes, max_nodes), NO_EDGE, jnp.int32)
    return BatchCarry(weights, jnp.zeros((max_nodes,), jnp.float32), active, age)


def pad_batch(batch: jax.Array, chunk_size: int):
    """(f32[C, chunk, F], bool[C, chunk]): ``batch`` cut into search blocks, padding masked."""
    size = batch.shape[0]
    chunk = min(chunk_size, size)
    blocks = -(-size // chunk)
    padded = jnp.zeros((blocks * chunk, batch.shape[1]), batch.dtype).at[:size].set(batch)
    valid = jnp.arange(blocks * chunk) < size
    return padded.reshape(blocks, chunk, -1), valid.reshape(blocks, chunk)


def _winners(carry: BatchCarry, blocks: jax.Array):
    def search(block):
        return two_nearest(block[:, :3], carry.weights[:, :3], carry.active)

    s1, s2, d1 = lax.map(search, blocks)
    return s1.reshape(-1), s2.reshape(-1), d1.reshape(-1)


def _only_if(ok, *indices, m: int):
    """The indices where ``ok``, else ``m`` (out of bounds, so a ``mode="drop"`` write is skipped).

    Writing a few entries conditionally this way costs O(1); selecting between two whole
    networks with ``jnp.where`` would copy the [M, M] age matrix at every mini-batch.
    """
    return tuple(jnp.where(ok, i, m) for i in indices)


def _insert_between(carry: BatchCarry, cfg: BatchGNGConfig) -> BatchCarry:
    """Fritzke's insertion: a node halfway between ``q`` (highest error) and its worst neighbour."""
    q = jnp.argmax(jnp.where(carry.active, carry.error, -jnp.inf))
    edge_q = carry.age[q] != NO_EDGE
    f = jnp.argmax(jnp.where(edge_q, carry.error, -jnp.inf))
    r = jnp.argmin(carry.active)  # first free slot
    ok = edge_q.any() & ~carry.active.all()
    qi, fi, ri = _only_if(ok, q, f, r, m=cfg.max_nodes)
    age = carry.age.at[qi, fi].set(NO_EDGE, mode="drop").at[fi, qi].set(NO_EDGE, mode="drop")
    for a, b in ((qi, ri), (ri, qi), (fi, ri), (ri, fi)):
        age = age.at[a, b].set(0, mode="drop")
    error = carry.error.at[qi].multiply(cfg.alpha, mode="drop")
    error = error.at[fi].multiply(cfg.alpha, mode="drop")
    error = error.at[ri].set(error[q], mode="drop")
    middle = 0.5 * (carry.weights[q] + carry.weights[f])
    return BatchCarry(
        weights=carry.weights.at[ri].set(middle, mode="drop"),
        error=error,
        active=carry.active.at[ri].set(True, mode="drop"),
        age=age,
    )


def learn_batch(carry: BatchCarry, blocks, valid, cfg: BatchGNGConfig, *, add_if_silent=False):
    """One BL-GNG iteration on one mini-batch, all its points at once.

    Winners ``s1``, ``s2`` of every point (by position); each winner moves ``eps_winner`` of the
    way to the mean of the points it won, each of its neighbours ``eps_neighbour`` of the way to
    the mean of the points its neighbours won (Fritzke's moves, averaged over the batch instead of
    applied one sample at a time); the edges of every winner age by one, every ``s1``-``s2``
    pair gets an edge of age 0, edges older than ``max_age`` go, then nodes without an edge
    (never below two nodes); errors add the squared winner distances; with ``add_if_silent``, the
    batch point farthest from its winner becomes a node joined to its two winners when that
    distance exceeds ``silent_factor`` times the mean edge length; then one insertion between
    the highest-error node and its worst neighbour; all errors decay.

    Args:
      carry: the network.
      blocks: f32[C, chunk, F] the mini-batch (``pad_batch``); valid: bool[C, chunk].
      cfg: the parameters.
      add_if_silent: Fast MS-BL-GNG's extra insertion.

    Returns:
      The network after the iteration.
    """
    m = cfg.max_nodes
    points = blocks.reshape(-1, blocks.shape[-1])
    valid = valid.reshape(-1)
    s1, s2, d1 = _winners(carry, blocks)
    has_second = valid & (s2 < m)
    weight = valid.astype(jnp.float32)
    won_sum = jax.ops.segment_sum(points * weight[:, None], s1, num_segments=m)
    won_count = jax.ops.segment_sum(weight, s1, num_segments=m)
    edge = (carry.age != NO_EDGE).astype(jnp.float32)
    near_sum = edge @ won_sum
    near_count = edge @ won_count
    w = carry.weights
    won_mean = won_sum / jnp.maximum(won_count, 1.0)[:, None]
    near_mean = near_sum / jnp.maximum(near_count, 1.0)[:, None]
    # Both moves from the weights before the batch, as Fritzke's deltas are.
    w = (
        w
        + jnp.where((won_count > 0)[:, None], cfg.eps_winner * (won_mean - w), 0.0)
        + jnp.where((near_count > 0)[:, None], cfg.eps_neighbour * (near_mean - w), 0.0)
    )

    won = won_count > 0
    age = carry.age
    age = jnp.where((age != NO_EDGE) & (won[:, None] | won[None, :]), age + 1, age)
    pair = jnp.zeros((m, m), bool).at[s1, jnp.where(has_second, s2, m)].set(True, mode="drop")
    pair = pair | pair.T
    age = jnp.where(pair, 0, age)
    age = jnp.where(age > cfg.max_age, NO_EDGE, age)
    linked = (age != NO_EDGE).any(axis=1)
    keep = carry.active & (linked | (jnp.sum(carry.active & linked) < 2))
    age = jnp.where(keep[:, None] & keep[None, :], age, NO_EDGE)
    error = jnp.where(keep, carry.error + jax.ops.segment_sum(d1 * weight, s1, num_segments=m), 0)
    carry = BatchCarry(weights=jnp.where(keep[:, None], w, 0.0), error=error, active=keep, age=age)

    if add_if_silent:
        carry = _add_silent(carry, points, valid, s1, s2, d1, cfg)
    carry = _insert_between(carry, cfg)
    return dataclasses.replace(carry, error=carry.error * cfg.decay)


def _add_silent(carry: BatchCarry, points, valid, s1, s2, d1, cfg: BatchGNGConfig):
    """Add-if-silent: the point no node answers (farthest from its winner) becomes a node."""
    m = cfg.max_nodes
    edge = carry.age != NO_EDGE
    pos = carry.weights[:, :3]
    length = jnp.sqrt(jnp.maximum(squared_distances(pos, pos), 0.0))
    n_ends = jnp.maximum(jnp.sum(edge), 1).astype(jnp.float32)
    mean_length = jnp.sum(jnp.where(edge, length, 0.0)) / n_ends
    far = jnp.argmax(jnp.where(valid, d1, -1.0))
    a, b = s1[far], s2[far]
    r = jnp.argmin(carry.active)
    ok = (
        (jnp.sum(edge) > 0)
        & (d1[far] > (cfg.silent_factor * mean_length) ** 2)
        & (b < m)
        & carry.active[a]
        & carry.active[jnp.minimum(b, m - 1)]
        & ~carry.active.all()
    )
    ri, ai, bi = _only_if(ok, r, a, jnp.minimum(b, m - 1), m=m)
    age = carry.age
    for u, v in ((ri, ai), (ai, ri), (ri, bi), (bi, ri)):
        age = age.at[u, v].set(0, mode="drop")
    return BatchCarry(
        weights=carry.weights.at[ri].set(points[far], mode="drop"),
        error=carry.error.at[ri].set(0.0, mode="drop"),
        active=carry.active.at[ri].set(True, mode="drop"),
        age=age,
    )


@functools.partial(jax.jit, static_argnames=("cfg", "add_if_silent"))
def learn_batch_jit(carry: BatchCarry, batch: jax.Array, cfg: BatchGNGConfig, add_if_silent=False):
    """``learn_batch`` on f32[B, F] (cut into search blocks here), compiled once per B."""
    blocks, valid = pad_batch(batch, cfg.chunk_size)
    return learn_batch(carry, blocks, valid, cfg, add_if_silent=add_if_silent)


@functools.partial(jax.jit, static_argnames=("batch_size", "n_batches"))
def _cut_pass(points, key, batch_size: int, n_batches: int):
    order = jax.random.permutation(key, points.shape[0])[: batch_size * n_batches]
    return points[order].reshape(n_batches, batch_size, points.shape[1])


def check_config(config, cls):
    cfg = config if config is not None else cls()
    if not isinstance(cfg, cls):
        raise TypeError(f"config must be a {cls.__name__}; got {type(cfg).__name__}")
    return cfg


def ms_bl_gng(
    points,
    *,
    seed: int | None = None,
    key: jax.Array | None = None,
    config: BatchGNGConfig | None = None,
    time_limit_s: float | None = None,
    return_info: bool = False,
):
    """MS-BL-GNG on one cloud: scales from ``D / 2^(L-1)``-point mini-batches to the full batch.

    Args:
      points: f32[D, 3] or f32[D, 6], as for ``jaxgng.fit``.
      seed: integer seed (default 0), or ``key``.
      key: a ``jax.random`` key.
      config: a ``BatchGNGConfig``.
      time_limit_s: stop after the first mini-batch that ends after this many seconds.
      return_info: also return a ``BaselineInfo`` (``epochs`` counts passes over the data).

    Returns:
      A ``jaxgng.GNGState``; with ``return_info``, ``(state, info)``.
    """
    cfg = check_config(config, BatchGNGConfig)
    limit = check_time_limit(time_limit_s)
    cloud = check_points(points, 2 ** (cfg.n_scales - 1) * 2, "ms_bl_gng")
    clock = Clock(limit)
    key = resolve_key(seed, key)
    init_key, pass_key = jax.random.split(key)
    points_j = jnp.asarray(cloud)
    carry = initial_carry(points_j, random_rows(init_key, len(cloud), 2), cfg.max_nodes)
    passes = 0
    for scale, target in enumerate(cfg.scale_targets(), start=1):
        n_batches = 2 ** (cfg.n_scales - scale)
        batch_size = len(cloud) // n_batches
        for _ in range(cfg.max_passes):
            batches = _cut_pass(
                points_j, jax.random.fold_in(pass_key, passes), batch_size, n_batches
            )
            passes += 1
            for batch in batches:
                carry = learn_batch_jit(carry, batch, cfg)
                jax.block_until_ready(carry.active)  # so the clock reads finished work
                if clock.expired():
                    return finish(carry.to_state(), passes, cfg.max_nodes, clock, return_info)
            if int(jnp.sum(carry.active)) >= target:
                break
    return finish(carry.to_state(), passes, cfg.max_nodes, clock, return_info)
