"""Plain numpy references of Alg. 3-5, written from the paper's equations with loops.

Each place where jaxgng may depart from the paper is a named keyword whose default is the
paper's equation; the tests pass the implementation's choice explicitly:

- ``node_error``: eq. 19 adds ``alpha * d^2`` (``"squared"``, the paper) or
  ``alpha * sqrt(d^2 + error_eps)`` (``"distance"``, the authors' 2-D code).
- ``spare_new``: nodes of the latest growth exempt from the eq.-29 deletion (the paper: no).
- ``isolated_after_prune``: delete the nodes the eq.-29 deletion leaves without an edge (the
  paper's Alg. 4 deletes isolated nodes only before it; jaxgng always does both, so that the
  map never holds an isolated node).
"""

import numpy as np


def learn_reference(weights, active, edges, batch, valid, cfg, *, node_error="squared"):
    """Eqs. 16-24 one point at a time, in float64; winners by a stable sort."""
    m, f = weights.shape
    w = weights.astype(np.float64)
    dw1, dw2 = np.zeros((m, f)), np.zeros((m, f))
    a1, a2, err = np.zeros(m), np.zeros(m), np.zeros(m)
    pairs = np.zeros((m, m), bool)
    slots = np.flatnonzero(active)
    for x, ok in zip(batch.astype(np.float64), valid):
        if not ok:
            continue
        d = np.array([np.sum((x[:3] - w[k, :3]) ** 2) for k in slots])
        order = np.argsort(d, kind="stable")
        s1 = slots[order[0]]
        s2 = slots[order[1]] if len(slots) > 1 else None
        if node_error == "squared":
            err[s1] += cfg.alpha * d[order[0]]
        else:
            err[s1] += cfg.alpha * np.sqrt(d[order[0]] + cfg.error_eps)
        dw1[s1] += cfg.alpha * (x - w[s1])
        a1[s1] += 1
        for j in range(m):
            if edges[s1, j]:
                dw2[j] += cfg.beta * (x - w[j])
                a2[j] += 1
        if s2 is not None:
            pairs[s1, s2] = pairs[s2, s1] = True  # eq. 26's edges are undirected
    return dict(
        delta_winner=dw1,
        delta_neighbour=dw2,
        count_winner=a1,
        count_neighbour=a2,
        error=err,
        pair_edges=pairs,
    )


def update_reference(
    weights,
    error,
    active,
    edges,
    fresh,
    acc,
    prune,
    cfg,
    *,
    spare_new=False,
    isolated_after_prune=False,
):
    """Eqs. 25-29; ``prune`` is the outcome of the 10% draw."""
    m = len(active)
    w = weights.astype(np.float64).copy()
    e = error.astype(np.float64) + acc["error"]
    active = active.copy()
    for k in range(m):
        if active[k]:
            w[k] += acc["delta_winner"][k] / (acc["count_winner"][k] + cfg.eps)
            w[k] += acc["delta_neighbour"][k] / (acc["count_neighbour"][k] + cfg.eps)
    c = np.zeros((m, m), bool)
    for k in range(m):
        for j in range(m):
            if k != j and (acc["pair_edges"][k, j] or acc["pair_edges"][j, k]):
                c[k, j] = active[k] and active[j]

    def delete(mask):
        if (active & ~mask).sum() < 2:
            return
        for k in range(m):
            if mask[k]:
                active[k] = False
                c[k, :] = False
                c[:, k] = False

    delete(active & ~c.any(axis=1))
    e = e * cfg.delta
    if prune:
        spared = fresh if spare_new else np.zeros_like(fresh)
        delete(active & (acc["count_winner"] == 0) & ~spared)
        if isolated_after_prune:
            delete(active & ~c.any(axis=1))
    w[~active] = 0
    e[~active] = 0
    return w, e, active, c


def grow_reference(weights, error, active, edges, cfg, dtype=np.float64):
    """Eqs. 30-35 one insertion at a time; ``dtype=np.float32`` does jaxgng's float32
    arithmetic step by step (the percentile too), for comparisons bit for bit."""
    w, e = weights.astype(dtype).copy(), error.astype(dtype).copy()
    active, c = active.copy(), edges.copy()
    m = len(active)
    if dtype == np.float64:
        g = int(np.sum(e[active] > np.percentile(e[active], cfg.growth_percentile)))
    else:
        ordered = np.sort(e[active])
        rank = np.float32(cfg.growth_percentile / 100.0) * np.float32(max(active.sum() - 1, 0))
        below = int(np.floor(rank))
        low, high = ordered[below], ordered[min(below + 1, len(ordered) - 1)]
        g = int(np.sum(e[active] > low + (high - low) * (rank - np.float32(below))))
    rho, half = dtype(cfg.rho), dtype(0.5)
    fresh = np.zeros(m, bool)
    for _ in range(g):
        if active.sum() >= m:
            break
        cand = np.flatnonzero(active & c.any(axis=1))
        q1 = cand[np.argmax(e[cand])]
        nb = np.flatnonzero(c[q1])
        q2 = nb[np.argmax(e[nb])]
        q3 = int(np.flatnonzero(~active)[0])
        w[q3] = half * (w[q1] + w[q2])
        c[q1, q2] = c[q2, q1] = False
        c[q1, q3] = c[q3, q1] = c[q2, q3] = c[q3, q2] = True
        e[q1] *= rho
        e[q2] *= rho
        e[q3] = half * (e[q1] + e[q2])
        active[q3] = True
        fresh[q3] = True
    return w, e, active, c, fresh
