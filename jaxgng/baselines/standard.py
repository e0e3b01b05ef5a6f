"""Standard GNG (Fritzke 1995, "A growing neural gas network learns topologies"), sample by sample.

Each sample is one step of a ``lax.scan``; one epoch (a random permutation of the whole cloud)
is one jitted program. The steps are Fritzke's, in his order:

1. winner ``s1`` and second winner ``s2`` (by position, the first three features);
2. every edge of ``s1`` ages by one;
3. ``error[s1] += |x - w_s1|^2``;
4. ``s1`` moves by ``eps_winner (x - w_s1)``, its neighbours by ``eps_neighbour (x - w_n)``;
5. the edge ``s1``-``s2`` is created or its age reset to 0;
6. edges older than ``max_age`` are removed, then nodes left without an edge;
7. every ``insert_every`` samples, a node goes halfway between the node ``q`` of highest error
   and its neighbour ``f`` of highest error; ``q``-``f`` is replaced by ``q``-``r``-``f``;
   ``error[q]`` and ``error[f]`` are multiplied by ``alpha`` and ``r`` takes the new
   ``error[q]``;
8. every error is multiplied by ``decay``.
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


@dataclasses.dataclass(frozen=True)
class StandardGNGConfig:
    """Fritzke's parameters (his 1995 values by default).

    Attributes:
      max_nodes: M; insertion stops there and the run stops at the end of the epoch that has it.
      eps_winner: epsilon_b, the winner's learning rate.
      eps_neighbour: epsilon_n, the learning rate of the winner's neighbours.
      max_age: a_max; an edge older than this is removed.
      alpha: error reduction of ``q`` and ``f`` at an insertion.
      decay: d, the factor every error is multiplied by after each sample.
      insert_every: lambda, samples between two insertions.
      max_epochs: upper bound on the passes over the data.
    """

    max_nodes: int = 2000
    eps_winner: float = 0.2
    eps_neighbour: float = 0.006
    max_age: int = 50
    alpha: float = 0.5
    decay: float = 0.995
    insert_every: int = 100
    max_epochs: int = 100

    def __post_init__(self):
        check_capacity(self.max_nodes)
        for name in ("max_age", "insert_every", "max_epochs"):
            check_positive_int(f"StandardGNGConfig.{name}", getattr(self, name))
        for name in ("eps_winner", "eps_neighbour", "alpha", "decay"):
            check_unit(f"StandardGNGConfig.{name}", getattr(self, name))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StandardCarry:
    """The sequential state, laid out so that one sample costs O(M) and no [M, M] copy.

    XLA:CPU copies a whole [M, M] matrix when a column of it is written inside a scan, and a
    symmetric age matrix needs a column write at every sample. So edge ``(i, j)`` is stored on
    both sides, ``born[i, j]`` and ``born[j, i]``, and exists iff both are ``>= 0``: removing it
    writes one side (``NO_EDGE``), creating or refreshing it writes both (a two-entry scatter).
    Its age is never stored: ``wins`` counts each node's wins, and since Fritzke ages an edge
    once per win of either end, ``age(i, j) = wins[i] + wins[j] - born[i, j]``, with ``born``
    set to ``wins[i] + wins[j]`` whenever the edge gets age 0.

    Attributes:
      weights: f32[M, F]. error: f32[M]. active: bool[M].
      born: i32[M, M] as above; ``NO_EDGE`` on at least one side where there is no edge.
      wins: i32[M] times each slot has won.
      degree: i32[M] edges per node (isolated nodes are found in O(M)).
      step: i32[] samples seen so far.
    """

    weights: jax.Array
    error: jax.Array
    active: jax.Array
    born: jax.Array
    wins: jax.Array
    degree: jax.Array
    step: jax.Array

    def edges(self) -> jax.Array:
        """bool[M, M] the symmetric adjacency."""
        both = jnp.minimum(self.born, self.born.T) >= 0
        return both & self.active[:, None] & self.active[None, :]

    def ages(self) -> jax.Array:
        """i32[M, M] edge ages, ``NO_EDGE`` where there is no edge."""
        age = self.wins[:, None] + self.wins[None, :] - self.born
        return jnp.where(self.edges(), age, NO_EDGE)


def initial_carry(first: jax.Array, second: jax.Array, max_nodes: int) -> StandardCarry:
    """Two unconnected nodes at ``first`` and ``second`` (f32[F] each), as Fritzke starts."""
    n_features = first.shape[0]
    weights = jnp.zeros((max_nodes, n_features), jnp.float32)
    weights = weights.at[0].set(first).at[1].set(second)
    return StandardCarry(
        weights=weights,
        error=jnp.zeros((max_nodes,), jnp.float32),
        active=jnp.arange(max_nodes) < 2,
        born=jnp.full((max_nodes, max_nodes), NO_EDGE, jnp.int32),
        wins=jnp.zeros((max_nodes,), jnp.int32),
        degree=jnp.zeros((max_nodes,), jnp.int32),
        step=jnp.zeros((), jnp.int32),
    )


EXPIRE_PER_SAMPLE = 3  # edges of s1 that can expire at one sample (see gng_step)


def gng_step(c: StandardCarry, x: jax.Array, cfg: StandardGNGConfig) -> StandardCarry:
    """One sample ``x`` (f32[F]) of Fritzke's algorithm: steps 1-6 (no insertion, no decay).

    Each [M, M] matrix gets exactly one small scatter per sample and is read only before it:
    XLA then updates it in place (two chained writes, or a column write, make XLA:CPU copy the
    16 MB matrices at every sample, 500x slower: 2026-12-14, commit e6e51d7, the 2-core CPU VM). So
    at most ``EXPIRE_PER_SAMPLE`` edges of s1 (the oldest) are removed at one sample; an edge's age
    only grows, so any further expired edge goes at the next win of either end. Edges age one by
    one, so more than one expiring at the same sample needs equal ages (the numpy reference test
    removes all at once).
    """
    m = c.active.shape[0]
    d = jnp.sum((c.weights[:, :3] - x[None, :3]) ** 2, axis=1)
    d = jnp.where(c.active, d, jnp.inf)
    s1 = jnp.argmin(d)
    s2 = jnp.argmin(d.at[s1].set(jnp.inf))

    # The one read of the matrix is a reduction, which XLA computes once, before the write: a
    # plain slice would be fused into (and recomputed by) every consumer, some after the
    # in-place update, and XLA would then copy the 16 MB matrix at every sample.
    sides = jnp.stack([c.born[s1], c.born[:, s1]])
    neighbours = (jnp.sum((sides >= 0).astype(jnp.int32), axis=0) == 2) & c.active
    born_row = jnp.sum(jnp.maximum(sides, 0), axis=0) // 2  # both sides agree on an edge
    wins = c.wins.at[s1].add(1)  # ages every edge of s1 by one
    error = c.error.at[s1].add(d[s1])
    pull = jnp.where(neighbours, cfg.eps_neighbour, 0.0).at[s1].set(cfg.eps_winner)
    weights = c.weights + pull[:, None] * (x[None, :] - c.weights)

    # The edge s1-s2 gets age 0, then the edges of s1 older than max_age go (oldest first).
    created = ~neighbours[s2]
    born_pair = wins[s1] + wins[s2]
    age = jnp.where(neighbours, wins[s1] + wins - born_row, -1).at[s2].set(0)
    expired = []
    for _ in range(EXPIRE_PER_SAMPLE):
        oldest = jnp.argmax(age)
        expired.append(jnp.where(age[oldest] > cfg.max_age, oldest, m))
        age = age.at[oldest].set(-1)
    expired = jnp.stack(expired)
    gone = jnp.zeros((m,), jnp.int32).at[expired].add(1, mode="drop")
    one = created.astype(jnp.int32)
    degree = c.degree.at[s1].add(one).at[s2].add(one) - gone
    degree = degree.at[s1].add(-jnp.sum(gone))
    survivors = c.active & (degree > 0)
    active = jnp.where(jnp.sum(survivors) >= 2, survivors, c.active)

    rows = jnp.concatenate([jnp.stack([s1, s2]), jnp.where(expired < m, s1, m)])
    cols = jnp.concatenate([jnp.stack([s2, s1]), expired])
    values = jnp.concatenate([jnp.stack([born_pair] * 2), jnp.full_like(expired, NO_EDGE)])
    born = c.born.at[rows, cols].set(values, mode="drop")
    return StandardCarry(weights, error, active, born, wins, degree, c.step + 1)


def insert_node(c: StandardCarry, cfg: StandardGNGConfig) -> StandardCarry:
    """Step 7: a node halfway between the highest-error node and its highest-error neighbour.

    Nothing happens when the network is full. Scalar-conditional writes (out-of-range rows are
    dropped) instead of ``lax.cond``, which would copy the [M, M] matrices.
    """
    m = c.active.shape[0]
    room = jnp.sum(c.active, dtype=jnp.int32) < m
    q = jnp.argmax(jnp.where(c.active & (c.degree > 0), c.error, -jnp.inf))
    linked_q = jnp.minimum(c.born[q], c.born[:, q]) >= 0
    f = jnp.argmax(jnp.where(linked_q & c.active, c.error, -jnp.inf))
    r = jnp.argmin(c.active)  # the first free slot
    rows = jnp.where(room, jnp.stack([q, f, q, r, f, r]), m)
    cols = jnp.stack([f, q, r, q, r, f])
    no_edge = jnp.int32(NO_EDGE)
    born = jnp.stack([no_edge, no_edge] + [c.wins[q] + c.wins[r]] * 2 + [c.wins[f] + c.wins[r]] * 2)
    error_q = jnp.where(room, c.error[q] * cfg.alpha, c.error[q])
    error_f = jnp.where(room, c.error[f] * cfg.alpha, c.error[f])
    error = c.error.at[q].set(error_q).at[f].set(error_f)
    middle = 0.5 * (c.weights[q] + c.weights[f])
    return dataclasses.replace(
        c,
        weights=c.weights.at[r].set(jnp.where(room, middle, c.weights[r])),
        error=error.at[r].set(jnp.where(room, error_q, error[r])),
        active=c.active.at[r].set(room | c.active[r]),
        born=c.born.at[rows, cols].set(born, mode="drop"),
        degree=c.degree.at[r].set(jnp.where(room, 2, c.degree[r])),
    )


def gng_block(c: StandardCarry, block: jax.Array, cfg: StandardGNGConfig) -> StandardCarry:
    """``insert_every`` samples (f32[lambda, F]), then one insertion: steps 1-8 on each."""

    def one(carry, x):
        carry = gng_step(carry, x, cfg)
        return dataclasses.replace(carry, error=carry.error * cfg.decay), None

    # Fritzke inserts after the lambda-th sample, then decays all errors; decay commutes with
    # the insertion's error products, so the last sample's decay may come first.
    c, _ = lax.scan(one, c, block)
    return insert_node(c, cfg)


@functools.partial(jax.jit, static_argnames="cfg", donate_argnums=0)
def _epoch(c: StandardCarry, points: jax.Array, order: jax.Array, cfg: StandardGNGConfig):
    def body(carry, rows):
        return gng_block(carry, points[rows], cfg), None

    c, _ = lax.scan(body, c, order.reshape(-1, cfg.insert_every))
    return c


@functools.partial(jax.jit, static_argnames="cfg")
def _start(points, key, cfg: StandardGNGConfig):
    rows = random_rows(key, points.shape[0], 2)
    return initial_carry(points[rows[0]], points[rows[1]], cfg.max_nodes)


def standard_gng(
    points,
    *,
    seed: int | None = None,
    key: jax.Array | None = None,
    config: StandardGNGConfig | None = None,
    time_limit_s: float | None = None,
    return_info: bool = False,
):
    """Fritzke's GNG on one cloud, until the node count at the end of an epoch reaches M.

    Args:
      points: f32[D, 3] or f32[D, 6] (xyz + rgb in [0, 1]); winners by position, as in
        ``jaxgng.fit``; colour moves with the same steps. NaN/Inf rows are dropped with a warning.
      seed: integer seed (default 0), or ``key``.
      key: a ``jax.random`` key.
      config: ``StandardGNGConfig()`` by default.
      time_limit_s: stop at the end of the first epoch that ends after this many seconds
        (for benchmarks; the info says so). None: no limit.
      return_info: also return a ``BaselineInfo``.

    Returns:
      A ``jaxgng.GNGState`` (``export_graph`` reads it); with ``return_info``, ``(state, info)``.
    """
    cfg = config if config is not None else StandardGNGConfig()
    if not isinstance(cfg, StandardGNGConfig):
        raise TypeError(f"config must be a StandardGNGConfig; got {type(cfg).__name__}")
    limit = check_time_limit(time_limit_s)
    cloud = check_points(points, max(2, cfg.insert_every), "standard_gng")
    key = resolve_key(seed, key)
    clock = Clock(limit)
    start_key, order_key = jax.random.split(key)
    points_j = jnp.asarray(cloud)
    carry = _start(points_j, start_key, cfg)
    epoch = 0
    for epoch in range(1, cfg.max_epochs + 1):
        order = jax.random.permutation(jax.random.fold_in(order_key, epoch), len(cloud))
        # Whole blocks of lambda samples: the D mod lambda samples last in this epoch's
        # random order wait for the next epoch.
        order = order[: len(cloud) // cfg.insert_every * cfg.insert_every]
        carry = _epoch(carry, points_j, order.astype(jnp.int32), cfg)
        if int(jnp.sum(carry.active)) >= cfg.max_nodes or clock.expired():
            break
    state = as_state(carry.weights, carry.error, carry.active, carry.ages())
    return finish(state, epoch, cfg.max_nodes, clock, return_info)
