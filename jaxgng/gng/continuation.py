"""Maps that keep learning: continue a fit from an existing map on a new cloud.

A camera keeps streaming frames, a robot comes back to a room: refitting from scratch throws
the map away. ``fit(points, init=state)`` keeps the nodes and edges of ``state`` and runs the
multi-scale phases on the new cloud; nodes where the new cloud has no point win nothing and
fade by the usual deletion rule (eq. 29), growth refills up to ``max_nodes``.

What continuing needs from the initialisation. The balanced mini-batches (Alg. 2) draw every
phase's points region by region, from ``n_starts`` regions of exactly ``B = D // n_starts``
points each. Without the distributed initialisation there are no regions, so a continued fit
cuts the new cloud, in the Hilbert order every fit sorts it into, into ``n_starts`` runs of
``B`` points (``curve_regions``): runs of a space-filling curve are compact patches, of equal
size, and cutting them costs one pass, computed by the program that sorts the cloud (a fresh fit
runs it too, so a continued fit compiles nothing a fresh fit does not). Running the
initialisation's partition instead (50 starts, each a pass over the cloud) and dropping the
nodes it placed gave the same QE on 20 pairs of 7-Scenes frames 50 apart (median 1.050x a fresh
fit against 1.055x for curve runs, measured in Z-order) in 0.56x a fresh fit's time against
0.43x (2026-12-15, commit 582d2f0, the 2-core CPU VM; CHANGELOG.md, issue 14). Grouping the points
by their nearest node of the old map was rejected: it gives regions of unequal size, which the
fixed-shape batches cannot take without another program, and a region the old map barely covers
would get almost no points, the opposite of what a map catching up with new ground needs.

Which phases. A fresh map needs every phase: the small early batches spread its first nodes
quickly, the last phase (half the cloud) refines them. A continued map is already in place, so
each continued epoch runs only the middle phases, with the one before the last twice: ``L-3,
L-2, L-2, L-1`` (3, 4, 4, 5 of the paper's six), whose batches read 36 of the 64 blocks (56 %)
of the cloud. On the 7-Scenes stream (experiments/studies/live_update.py, the 2-core CPU VM,
2026-12-24, commit b950c0c) that gives 1.008x the QE of a fresh fit (median of the 100 pairs
of frames 10 apart; max 1.022x) and 1.009x on the 50 pairs 20 apart (max 1.021x), where
3, 4, 5 gave 1.017x (max 1.043x) and 1.021x (max 1.052x): the second phase-4 batch moves the
nodes the first one left short of the new cloud, at about a fifth more time. 3, 3, 4, 5
(1.018x, max 1.034x) and, earlier (2026-12-20, commit 0421586), 4, 4, 5 (max 1.066x: phase 3's
smaller batches are what moves nodes onto new ground) and 3, 4, 5, 4 (1.030x) were worse. With
fewer than four middle phases (``n_phases`` below 5) they run once each.
All these learnings run at the full capacity (the old nodes may sit in any slot).
Far, disconnected new points (no existing edge leads there) are reached more slowly than by
a fresh fit, since growth only splits existing edges.

Where the new cloud left the old map (``refresh``, before the phases). The usual deletion rule
(eq. 29) deletes a node that wins no point of a mini-batch with probability ``prune_probability``
per update, and growth only splits existing edges: a map carried onto a frame that sees new
ground keeps its stale nodes for several updates and reaches the new ground one edge split at a
time. So a continued fit first takes an even sample of the new cloud (``SAMPLE_PER_NODE``
points per node of the old map, so the cost does not grow with the cloud), finds each sampled
point's nearest node, and

* deletes every node that wins no sampled point: eq. 29's rule applied once to a batch spread
  over the whole cloud, and without the coin, which frees the slots of the regions the camera
  no longer sees (a node that wins none of 8 points per node holds a handful at most);
* seeds nodes on the ground no node covers: farthest-point sampling (the distributed
  initialisation's eq. 7 criterion, farthest from the nodes so far) of the sampled points
  farther than ``SEED_SPACINGS`` median edge lengths from every node, each seed a node at that
  point joined to its nearest node, until every sampled point is within that distance or the
  free slots run out.

Measured (2026-12-15, commit 89a4873, the 2-core CPU VM; every figure of this paragraph)
on 12 pairs of 7-Scenes frames 10 apart (the frames where carried maps fell behind, and
others), the whole cloud instead of a sample: QE of the continued map against a fresh fit,
median 1.033x without this step, 1.024x with it; frame 800 from 1.119x to 1.024x, frame 790 from
1.056x to 1.029x; pairs that see no new ground unchanged (a few seeds). 2 edge lengths seeded
about twice as many nodes as 3 for the same QE; below 2 the seeds would land between nodes of a
covered surface. On 16 pairs (every 6th frame) the sample of 8 points per node gave the same QE
as the whole cloud (median 1.017x, max 1.028x) for 27 ms of the 45-87 ms. Dropping phase 3
instead (phases 4-5 only) would save more time but loses QE (1.024x median, 1.055x max).

The continued epochs are numbered after the ``max_epochs`` a fresh fit may use: their slot
bound (``learning.slot_bounds``) is then all ``M`` slots, as the old map's nodes may sit in
any slot, and their random keys never repeat a fresh fit's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxgng._util.division import divmod_rows
from jaxgng.gng.config import GNGConfig
from jaxgng.gng.state import ERROR_LIMIT, GNGState

# Seeds go on points farther than this many median edge lengths of the old map from every node.
SEED_SPACINGS = 2.0
# Points per node of the even sample of the new cloud that refresh judges the old map by.
SAMPLE_PER_NODE = 8


def curve_regions(valid: jax.Array, n_regions: int) -> tuple[jax.Array, jax.Array]:
    """Regions of a cloud in Hilbert order: ``n_regions`` consecutive runs of ``B`` valid points.

    Args:
      valid: bool[D] of a cloud sorted by ``curves.spatial_order`` (valid rows first).
      n_regions: static, the region count (``GNGConfig.n_starts``).

    Returns:
      labels: i32[D] the run of each point, ``n_regions`` for the ``n_valid % n_regions``
        left over and for padding (as the initialisation labels them).
      per_region: i32[] ``B = n_valid // n_regions``.
    """
    per_region = jnp.sum(valid, dtype=jnp.int32) // n_regions
    rank = jnp.arange(valid.shape[0], dtype=jnp.int32)
    run = divmod_rows(rank, jnp.maximum(per_region, 1))[0]
    return jnp.where(rank < per_region * n_regions, run, n_regions), per_region


def continued_epoch(epoch: int, cfg: GNGConfig) -> int:
    """The epoch number the jitted phases get for epoch ``epoch`` (1-based) of a continued fit."""
    return cfg.max_epochs + epoch


def continued_phases(cfg: GNGConfig) -> list[int]:
    """The 1-based phases each epoch of a continued fit runs: ``L-3, L-2, L-2, L-1`` (module
    docstring), or ``L-3 .. L-1`` once each (at least phase 1) when that is fewer than three."""
    last = max(1, cfg.n_phases - 1)
    phases = list(range(max(1, cfg.n_phases - 3), last + 1))
    if len(phases) == 3:
        phases.insert(2, phases[1])
    return phases


def check_init(init, cfg: GNGConfig, n_features: int, n_cams: int | None = None) -> GNGState:
    """``init``, checked to be a state the jitted phases take without compiling anything new.

    Args:
      init: a ``GNGState`` from ``fit`` (or, with ``n_cams``, from ``fit_batch``).
      cfg: the config of the continued fit; its ``max_nodes`` must be the state's capacity.
      n_features: F of the new cloud(s).
      n_cams: the batch size C for ``fit_batch``; None for one map.

    Raises:
      TypeError: not a GNGState.
      ValueError: capacity, feature width or batch axis differ from the new fit's; a map with
        fewer than two nodes; non-finite node weights or origin; negative or huge errors.
    """
    if not isinstance(init, GNGState):
        raise TypeError(
            f"init must be a jaxgng.GNGState (the map fit returned); got {type(init).__name__}"
        )
    batch = () if n_cams is None else (n_cams,)
    weights = np.asarray(init.weights)
    if weights.ndim != len(batch) + 2:
        if n_cams is None:
            raise ValueError(
                f"init has a batch axis (weights {weights.shape}): continue one map with "
                "fit(points, init=jaxgng.select(state, c)), or a batch with fit_batch"
            )
        raise ValueError(
            f"init must be a batch of {n_cams} maps (weights [{n_cams}, M, F], from fit_batch); "
            f"got weights {weights.shape}"
        )
    if weights.shape[: len(batch)] != batch:
        raise ValueError(
            f"init holds {weights.shape[0]} maps but the batch has {n_cams} clouds: give one "
            "map per cloud"
        )
    if weights.dtype != np.float32:
        raise ValueError(f"init.weights must be float32; got {weights.dtype}")
    capacity, width = weights.shape[-2:]
    if capacity != cfg.max_nodes:
        raise ValueError(
            f"init has capacity {capacity} but config.max_nodes is {cfg.max_nodes}: continue "
            f"with GNGConfig(max_nodes={capacity}, ...), the config the map was fitted with"
        )
    if width != n_features:
        raise ValueError(
            f"init has {width} features per node but the new cloud has {n_features}: continue "
            f"a {'xyz + rgb' if width == 6 else 'xyz'} map with a cloud of the same columns"
        )
    m = cfg.max_nodes
    want = {
        "error": (batch + (m,), np.float32),
        "active": (batch + (m,), np.bool_),
        "edges": (batch + (m, m), np.bool_),
        "fresh": (batch + (m,), np.bool_),
    }
    for name, (shape, dtype) in want.items():
        leaf = np.asarray(getattr(init, name))
        if leaf.shape != shape or leaf.dtype != dtype:
            raise ValueError(
                f"init.{name} must be {np.dtype(dtype).name}{list(shape)}; got "
                f"{leaf.dtype}{list(leaf.shape)}: pass a state made by fit / fit_batch"
            )
    if not np.isfinite(weights).all() or not np.isfinite(np.asarray(init.error)).all():
        raise ValueError("init holds NaN or Inf weights or errors: continue from a fitted map")
    error = np.asarray(init.error)
    if error.min() < 0 or error.max() >= ERROR_LIMIT:
        raise ValueError(
            f"init's node errors must lie in [0, {ERROR_LIMIT:g}); got [{error.min():g}, "
            f"{error.max():g}]: continue from a fitted map"
        )
    if init.origin is not None:
        origin = np.asarray(init.origin)
        if origin.shape != batch + (3,) or origin.dtype != np.float32:
            raise ValueError(
                f"init.origin must be None or float32{list(batch + (3,))}; got "
                f"{origin.dtype}{list(origin.shape)}: pass a state made by fit / fit_batch"
            )
        if not np.isfinite(origin).all():
            raise ValueError("init.origin holds NaN or Inf: continue from a fitted map")
    nodes = np.asarray(init.active).sum(axis=-1)
    if np.any(nodes < 2):
        raise ValueError(
            f"init has maps with {int(np.min(nodes))} node(s); continuing needs at least two "
            "(a map with an edge): fit afresh instead"
        )
    return init


def refresh(state: GNGState, cloud: np.ndarray) -> tuple[GNGState, dict]:
    """The old map made ready for a new cloud: stale nodes deleted, uncovered ground seeded.

    Args:
      state: one map (a checked ``init``), capacity M.
      cloud: f32[D, F] the new cloud's finite points (F the map's feature width), D >= 1.

    Returns:
      The map with every node that wins no point of an even sample of ``cloud``
      (``SAMPLE_PER_NODE`` points per node) deleted, with its edges, and seed nodes added
      (module docstring), and ``{"deleted": n, "seeded": n}``. Every node
      keeps at least one edge: a node whose edges all went to deleted nodes is joined to its
      nearest remaining node. Deterministic: the same inputs give the same map.
    """
    weights = np.array(state.weights)
    active = np.array(state.active)
    edges = np.array(state.edges)
    error = np.array(state.error)
    fresh = np.zeros_like(active)
    ids = np.flatnonzero(active)
    # An even sample of about SAMPLE_PER_NODE points per node, as eq. 29 judges a node by a
    # mini-batch: a node that wins none of them holds a handful of points at most, and the
    # cost no longer grows with the cloud.
    cloud = cloud[:: max(1, len(cloud) // (SAMPLE_PER_NODE * len(ids)))]
    xyz = np.ascontiguousarray(cloud[:, :3], np.float32)
    spacing = _median_edge_length(weights, edges, ids)
    # A KD-tree, not ``assign``'s exact search: which of two equally near nodes a point goes
    # to does not matter here, and the tree is faster on small sets (25 ms against 80 ms for
    # a 60k-point frame; 2026-12-15, commit 89a4873, the 2-core CPU VM).
    # imported here: scipy.spatial costs 0.5 s of `import jaxgng` (2026-12-19, commit d6f4ab6,
    # the 2-core CPU VM) for users who never continue
    from scipy.spatial import cKDTree

    distance, nearest = cKDTree(weights[ids, :3]).query(xyz, workers=-1)
    wins = np.bincount(nearest, minlength=len(ids))
    dead = ids[wins == 0]
    active[dead] = False
    alive = np.ones(len(active), bool)
    alive[dead] = False
    # two passes over the matrix, not a scattered write of every dead column in every row
    np.logical_and(edges, alive[:, None], out=edges)
    np.logical_and(edges, alive[None, :], out=edges)
    error[dead] = 0.0
    live = ids[wins > 0]
    _join_isolated(weights, edges, live)

    # Farthest-point seeding among the uncovered points only (the others never qualify).
    limit = SEED_SPACINGS * spacing
    far = np.flatnonzero(distance > limit)
    far_xyz = xyz[far]
    gap = distance[far].astype(np.float32)
    owner = ids[nearest[far]]  # the node each uncovered point is nearest to
    free = np.flatnonzero(~active)
    seeded = 0
    # In place, into buffers made once: the loop runs once per seed (hundreds after a large
    # move) and its temporaries cost more than its arithmetic.
    offset = np.empty_like(far_xyz)
    to_seed = np.empty(len(far), np.float32)
    while seeded < len(free) and len(far):
        pick = int(np.argmax(gap))
        if not gap[pick] > limit:
            break
        slot, anchor = free[seeded], int(owner[pick])
        point = far[pick]
        weights[slot] = cloud[point]
        active[slot] = fresh[slot] = True
        error[slot] = 0.0
        edges[slot, anchor] = edges[anchor, slot] = True
        seeded += 1
        np.subtract(far_xyz, xyz[point], out=offset)
        np.einsum("ij,ij->i", offset, offset, out=to_seed)
        np.sqrt(to_seed, out=to_seed)
        owner[to_seed < gap] = slot
        np.minimum(gap, to_seed, out=gap)  # the nearer of the two: where(closer, to_seed, gap)
    # Fresh device arrays of exactly the dtypes the phases were compiled for.
    new = GNGState(
        weights=jnp.asarray(weights, jnp.float32),
        error=jnp.asarray(error, jnp.float32),
        active=jnp.asarray(active, jnp.bool_),
        edges=jnp.asarray(edges, jnp.bool_),
        fresh=jnp.asarray(fresh, jnp.bool_),
    )
    return new, {"deleted": int(len(dead)), "seeded": seeded}


def _median_edge_length(weights, edges, ids) -> float:
    """The median xyz length of the edges of up to 256 nodes of ``ids`` (0 without edges).

    An even sample of the nodes' rows: the median of a few hundred edges is the map's spacing
    to a percent or so, and reading all of ``edges`` (M x M) costs more than the KD-tree.
    """
    rows = ids[:: max(1, len(ids) // 256)]
    # 1-D nonzero then divmod: numpy's 2-D nonzero took 1.6 ms of a 17 ms refresh, this 0.1 ms
    sample, cols = np.divmod(np.flatnonzero(edges[rows]), edges.shape[1])
    if not len(sample):
        return 0.0
    gap = weights[rows[sample], :3] - weights[cols, :3]
    return float(np.median(np.sqrt(np.sum(gap * gap, axis=1))))


def _join_isolated(weights, edges, live) -> None:
    """Join each node of ``live`` that has no edge to its nearest other node of ``live``."""
    if len(live) < 2:
        return
    for node in live[~edges.any(axis=1)[live]]:
        d = np.sum((weights[live, :3] - weights[node, :3]) ** 2, axis=1)
        d[live == node] = np.inf
        other = live[int(np.argmin(d))]
        edges[node, other] = edges[other, node] = True
