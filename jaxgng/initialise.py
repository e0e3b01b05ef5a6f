"""Distributed initialisation (Alg. 1, eqs. 6-13) with fixed shapes and masks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng.config import GNGConfig
from jaxgng.state import GNGState, empty_state


def smallest_k_mask(dist: jax.Array, k: jax.Array) -> jax.Array:
    """bool[D]: exactly the ``k`` smallest of ``dist``, ties taken in index order.

    Args:
      dist: f32[D] non-negative distances, ``+inf`` where a point must not be taken.
      k: i32[], ``0 <= k <=`` the number of finite entries.

    A strided sample of 8192 distances brackets the k-th smallest (``_bracket``, three counting
    passes); the at most 65536 values inside the bracket are gathered and sorted, which gives
    the k-th exactly. Where the bracket misses or holds more (many ties), the threshold is found
    by bisection on the value, stopping as soon as exactly ``k`` values lie at or below it
    (15-25 counting passes for a million distinct values). Either way only values tied across
    the threshold need the running count that takes the first of them. On XLA:CPU both are far
    cheaper than sorting all ``D`` values.
    """
    k = jnp.asarray(k, jnp.int32)

    def count(v):
        return jnp.sum(dist <= v, dtype=jnp.int32)

    # Invariant: count(lo) < k <= count(hi) = n_hi.
    def unresolved(bounds):
        lo, hi, n_hi = bounds
        mid = 0.5 * (lo + hi)
        return (n_hi != k) & (mid > lo) & (mid < hi)

    def halve(bounds):
        lo, hi, n_hi = bounds
        mid = 0.5 * (lo + hi)
        n = count(mid)
        enough = n >= k
        return jnp.where(enough, lo, mid), jnp.where(enough, mid, hi), jnp.where(enough, n, n_hi)

    top = jnp.max(jnp.where(jnp.isfinite(dist), dist, -1.0))
    lo, hi, n_lo, n_hi = _bracket(dist, k, top, count)
    sure = (n_lo < k) & (k <= n_hi) & (n_hi - n_lo <= _BRACKET_CAP)

    def from_bracket(_):
        # Every value in (lo, hi], at most _BRACKET_CAP of them, sorted: the k-th is exact.
        inside = (dist > lo) & (dist <= hi)
        (rows,) = jnp.nonzero(inside, size=_BRACKET_CAP, fill_value=dist.shape[0])
        values = jnp.sort(jnp.where(rows < dist.shape[0], dist[rows % dist.shape[0]], jnp.inf))
        threshold = values[jnp.maximum(k - n_lo - 1, 0)]
        return threshold, count(threshold)

    def by_bisection(_):
        start = (jnp.float32(-1.0), top, count(top))
        _, threshold, n_hi = lax.while_loop(unresolved, halve, start)
        return threshold, n_hi

    threshold, n_hi = lax.cond(sure, from_bracket, by_bisection, None)

    def with_ties(_):
        below = dist < threshold
        tied = dist == threshold
        room = k - jnp.sum(below, dtype=jnp.int32)
        return below | (tied & (jnp.cumsum(tied, dtype=jnp.int32) <= room))

    mask = lax.cond(n_hi == k, lambda _: dist <= threshold, with_ties, None)
    return mask & (k > 0)


_BRACKET_SAMPLE = 8192  # distances sampled to bracket the k-th smallest
_BRACKET_CAP = 65536  # the most values a bracket may hold for its exact sort


def _bracket(dist, k, top, count):
    """(lo, hi, count(lo), count(hi)): a value range that very likely holds the k-th smallest.

    From a strided sample of ``dist``: the sample's order statistics around the k-th value's
    expected rank, widened by 5 binomial standard deviations. Three counting passes (the
    finite values, lo, hi); the caller checks ``count(lo) < k <= count(hi)``.
    """
    n = dist.shape[0]
    stride = max(1, n // _BRACKET_SAMPLE)
    sample = jnp.sort(dist[::stride])
    n_sample = jnp.sum(jnp.isfinite(sample), dtype=jnp.int32).astype(jnp.float32)
    n_finite = jnp.maximum(jnp.sum(jnp.isfinite(dist), dtype=jnp.int32), 1).astype(jnp.float32)
    rank = k.astype(jnp.float32) * n_sample / n_finite
    share = jnp.maximum(1.0 - rank / jnp.maximum(n_sample, 1.0), 0.0)
    spread = 5.0 * jnp.sqrt(rank * share) + 2.0
    below = jnp.floor(rank - spread).astype(jnp.int32) - 1
    above = jnp.ceil(rank + spread).astype(jnp.int32)
    last = sample.shape[0] - 1
    lo = jnp.where(below >= 0, sample[jnp.clip(below, 0, last)], jnp.float32(-1.0))
    hi = jnp.where(above.astype(jnp.float32) < n_sample, sample[jnp.clip(above, 0, last)], top)
    return lo, hi, count(lo), count(hi)


def farthest_k_mask(dist: jax.Array, remaining: jax.Array, k: jax.Array) -> jax.Array:
    """bool[D]: the ``k`` points of ``remaining`` farthest by ``dist`` (the start's "last batch").

    The complement of the ``n_left - k`` nearest, so ties go the same way as in
    ``smallest_k_mask``. Requires ``0 <= k <= n_left`` (``n_left`` the remaining count).
    """
    n_left = jnp.sum(remaining, dtype=jnp.int32)
    return ~smallest_k_mask(jnp.where(remaining, dist, jnp.inf), n_left - k)


def pick_candidate(candidates: jax.Array, ticket: jax.Array) -> jax.Array:
    """i32[]: the candidate with the largest ticket (u32[D]), ties to the lower index.

    Candidates' tickets get the top bit and everyone else's is 0, so the pick is a candidate
    even when every candidate's ticket is 0 (a plain argmax would then return index 0).
    """
    marked = (ticket >> 1) | np.uint32(1 << 31)
    return jnp.argmax(jnp.where(candidates, marked, np.uint32(0))).astype(jnp.int32)


def _mix32(x: jax.Array) -> jax.Array:
    """A bijective 32-bit integer hash (lowbias32): cheap per-point tickets from one random word."""
    x = x ^ (x >> 16)
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> 16)


def initialise(points: jax.Array, valid: jax.Array, key: jax.Array, cfg: GNGConfig):
    """Place ``n_starts`` pairs of nodes spread over the cloud and split it into regions.

    For each start t (eqs. 7-13): pick a random point of the "far end" of the remaining data,
    i.e. among the ``B`` remaining points farthest from the previous start (the paper keeps the
    data sorted by distance to the previous start and draws from its last batch); pair it with
    the point of rank ``cfg.neighbour_rank`` in distance (rank 0 is the start itself, so rank 2
    is the paper's "third closest"), join them by an edge, and take the ``B = n_valid // eta``
    nearest remaining points as region t. The first start is drawn from the whole cloud: before
    any sorting, the paper's "last batch" is whatever the input order puts last (the bottom rows
    of a depth image), which should not matter to the user.

    Args:
      points: f32[D, F].
      valid: bool[D] which rows are points (False rows are padding and never used).
      key: the random key of the initialisation.
      cfg: static config.

    Returns:
      state: the initial network, ``2 * n_starts`` nodes.
      labels: i32[D] the region of each point, ``n_starts`` for the points in none (padding
        and the ``n_valid % n_starts`` left over).
      per_region: i32[] ``B``, the number of points in each region.
    """
    n_points, n_features = points.shape
    eta = cfg.n_starts
    index = jnp.arange(n_points, dtype=jnp.uint32)
    planes = [points[:, k] for k in range(3)]  # one array per coordinate: faster on XLA:CPU
    per_region = jnp.sum(valid, dtype=jnp.int32) // eta
    state = empty_state(cfg.max_nodes, n_features)

    def start(t, carry):
        weights, edges, labels, remaining, candidates = carry
        # A uniform pick among the candidates: the largest hashed ticket, the hash seeded by one
        # random word per start (threefry for every point would cost more than the bisections).
        salt = jax.random.bits(jax.random.fold_in(key, t), (), jnp.uint32)
        first = pick_candidate(candidates, _mix32(index ^ salt))
        dist = sum((plane - plane[first]) ** 2 for plane in planes)
        # The start is rank 0; drop it and the next ranks below neighbour_rank.
        dist = jnp.where(remaining, dist, jnp.inf)
        masked = dist.at[first].set(jnp.inf)
        for _ in range(cfg.neighbour_rank - 1):
            masked = masked.at[jnp.argmin(masked)].set(jnp.inf)
        second = jnp.argmin(masked)

        region = smallest_k_mask(dist, per_region)
        labels = jnp.where(region, t, labels)
        remaining = remaining & ~region
        candidates = lax.cond(
            t < eta - 1,  # after the last start nothing is drawn: skip the selection
            lambda: remaining & farthest_k_mask(dist, remaining, per_region),
            lambda: remaining,
        )

        weights = weights.at[2 * t].set(points[first]).at[2 * t + 1].set(points[second])
        edges = edges.at[2 * t, 2 * t + 1].set(True).at[2 * t + 1, 2 * t].set(True)
        return weights, edges, labels, remaining, candidates

    labels = jnp.full((n_points,), eta, jnp.int32)
    carry = (state.weights, state.edges, labels, valid, valid)
    weights, edges, labels, _, _ = lax.fori_loop(0, eta, start, carry)
    active = jnp.arange(cfg.max_nodes) < 2 * eta
    state = GNGState(
        weights=weights, error=state.error, active=active, edges=edges, fresh=state.fresh
    )
    return state, labels, per_region
