"""Plain numpy Fritzke GNG (1995), one sample at a time, with a dense symmetric age matrix.

Slots as in the JAX version (fixed capacity, a new node takes the first free slot), so the two
can be compared node by node.
"""

import numpy as np


def reference_gng(first, second, samples, cfg, capacity):
    """Run Fritzke's steps on ``samples`` (f64[T, F]); returns (weights, error, active, age)."""
    f = len(first)
    w = np.zeros((capacity, f))
    w[0], w[1] = first, second
    err = np.zeros(capacity)
    active = np.zeros(capacity, bool)
    active[:2] = True
    age = np.full((capacity, capacity), -1, np.int64)  # -1: no edge
    for t, x in enumerate(samples, start=1):
        slots = np.flatnonzero(active)
        d = np.array([np.sum((x[:3] - w[k, :3]) ** 2) for k in slots])
        order = np.argsort(d, kind="stable")
        s1, s2 = slots[order[0]], slots[order[1]]
        for j in range(capacity):  # age the edges of s1
            if age[s1, j] >= 0:
                age[s1, j] += 1
                age[j, s1] += 1
        err[s1] += d[order[0]]
        w[s1] += cfg.eps_winner * (x - w[s1])
        for j in range(capacity):
            if age[s1, j] >= 0:
                w[j] += cfg.eps_neighbour * (x - w[j])
        age[s1, s2] = age[s2, s1] = 0
        for i in range(capacity):
            for j in range(capacity):
                if age[i, j] > cfg.max_age:
                    age[i, j] = -1
        isolated = active & ~(age >= 0).any(axis=1)
        if (active & ~isolated).sum() >= 2:
            active &= ~isolated
        if t % cfg.insert_every == 0 and active.sum() < capacity:
            candidates = [k for k in np.flatnonzero(active) if (age[k] >= 0).any()]
            q = max(candidates, key=lambda k: (err[k], -k))
            nbrs = [j for j in range(capacity) if age[q, j] >= 0]
            fn = max(nbrs, key=lambda k: (err[k], -k))
            r = int(np.flatnonzero(~active)[0])
            w[r] = 0.5 * (w[q] + w[fn])
            age[q, fn] = age[fn, q] = -1
            age[q, r] = age[r, q] = age[fn, r] = age[r, fn] = 0
            err[q] *= cfg.alpha
            err[fn] *= cfg.alpha
            err[r] = err[q]
            active[r] = True
        err *= cfg.decay
    return w, err, active, age
