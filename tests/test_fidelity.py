"""The paper's equations where the code could drift: exact winners, eq. 7, the 10 % deletion,
small clouds, the candidate search against the full one, and the initialisation's corners."""

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng._util.curves import hilbert_codes, spatial_order
from jaxgng.gng.batches import shuffle_regions
from jaxgng.gng.initialise import initialise, pick_candidate, smallest_k_mask
from jaxgng.gng.learning import SEARCH_CHUNK, learn, update
from jaxgng.gng.winners import node_blocks, two_nearest, two_nearest_block, two_nearest_indexed


def sheet(seed, n):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, 2))
    return np.c_[a, 0.2 * np.sin(2 * a[:, 0])].astype(np.float32)


def reference_two_nearest(points, nodes, active):
    """A stable sort of the float32 squared distances: ties to the lower index."""
    d = ((points[:, None, :] - nodes[None, :, :]) ** 2).astype(np.float32)
    d = (d[..., 0] + d[..., 1]) + d[..., 2]  # the order squared_distances sums in
    d = np.where(active[None, :], d, np.inf)
    order = np.argsort(d, axis=1, kind="stable")
    return order[:, 0], order[:, 1]


@pytest.mark.parametrize("m", [2000, 4096])
def test_two_nearest_is_exact_with_ties_at_large_m(m):
    # Integer grid coordinates: many distances are exactly equal in float32.
    rng = np.random.default_rng(m)
    nodes = rng.integers(0, 12, (m, 3)).astype(np.float32)
    nodes[1::7] = nodes[::7][: len(nodes[1::7])]  # exact duplicates too
    active = rng.uniform(size=m) < 0.9
    points = rng.integers(0, 12, (300, 3)).astype(np.float32) + 0.5 * rng.integers(0, 2, (300, 3))
    s1, s2, d1 = jax.jit(two_nearest)(points, nodes, active)
    want1, want2 = reference_two_nearest(points, nodes, active)
    np.testing.assert_array_equal(s1, want1)
    np.testing.assert_array_equal(s2, want2)
    np.testing.assert_array_equal(d1, np.sum((points - nodes[want1]) ** 2, axis=1))


def tied_grid_case():
    """Nodes on a coarse integer grid with duplicates, points on a finer one: exact ties."""
    rng = np.random.default_rng(0)
    nodes = rng.integers(0, 40, (500, 3)).astype(np.float32) * 0.05
    nodes[250:300] = nodes[200:250]  # duplicated nodes: exact ties across the candidate cut
    active = rng.uniform(size=500) < 0.95
    points = rng.integers(0, 80, (32768, 3)).astype(np.float32) * 0.025
    valid = rng.uniform(size=32768) < 0.9
    order = np.asarray(spatial_order(jnp.asarray(points), jnp.asarray(valid)))
    return points[order], valid[order], jnp.asarray(nodes), jnp.asarray(active)


def test_node_blocks_hold_every_active_node_once_inside_its_box():
    _, _, nodes, active = tied_grid_case()
    blocks = jax.jit(node_blocks)(nodes, active)
    ids = np.asarray(blocks.ids)
    m = len(nodes)
    assert ids.shape == (-(-m // 16), 16)
    held = ids[ids < m].astype(int)
    np.testing.assert_array_equal(np.sort(held), np.flatnonzero(np.asarray(active)))
    for j in range(3):
        plane = np.asarray(blocks.planes[j])
        np.testing.assert_array_equal(plane[ids < m], np.asarray(nodes)[held, j])
        assert np.all(plane[ids == m] == 3e38)  # padding is infinitely far from every point
        low, high = np.asarray(blocks.low[j]), np.asarray(blocks.high[j])
        inside = ids < m
        assert np.all(np.where(inside, plane >= low[:, None], True))
        assert np.all(np.where(inside, plane <= high[:, None], True))


def test_block_search_equals_full_search_with_ties():
    points, valid, nodes, active = tied_grid_case()
    chunks, ok = points.reshape(-1, 32, 3), valid.reshape(-1, 32)
    planes = [chunks[:, :, j] for j in range(3)]
    blocks = node_blocks(nodes, active)
    search = jax.jit(two_nearest_indexed, static_argnames=("n_pick", "none"))
    near = search(planes, ok, blocks, n_pick=2, none=len(nodes))
    full = jax.jit(jax.vmap(lambda p: two_nearest(p, nodes, active)))(chunks)
    proved = np.asarray(near[3])
    assert 0 < proved.sum() < len(proved)  # both outcomes occur, so both are tested
    for got, want in zip(near[:3], full):
        np.testing.assert_array_equal(
            np.asarray(got)[proved][ok[proved]], np.asarray(want)[proved][ok[proved]]
        )


def test_chunked_search_equals_full_search_on_both_paths():
    points, valid, nodes, active = tied_grid_case()
    points[::4096] += 5.0  # far outliers: their chunks need the full search
    valid[-2048:] = False  # a padded tail: four steps hold no point
    # steps of 16 chunks of 32 points, as learn_rows searches them
    steps = points.reshape(-1, 16, 32, 3)
    ok = valid.reshape(-1, 16, 32)
    blocks = node_blocks(nodes, active)
    search = jax.jit(two_nearest_block, static_argnames="n_pick")
    full = jax.jit(jax.vmap(lambda p: two_nearest(p, nodes, active)))(points.reshape(-1, 32, 3))
    falls = []
    first_tier = jax.jit(two_nearest_indexed, static_argnames=("n_pick", "none"))
    for n_pick in (1, 2, 3):  # failed chunks are retried in 4 n_pick of the 32 blocks
        found = [
            search([b[..., j] for j in range(3)], o, nodes, active, blocks, n_pick=n_pick)
            for b, o in zip(steps, ok)
        ]
        *got, fell_back = (np.concatenate([np.asarray(f[i]) for f in found]) for i in range(4))
        falls.append(int(np.sum(fell_back)))
        assert 0 < falls[-1] < len(fell_back), n_pick  # both paths are taken
        failed_first = sum(
            int(
                np.sum(
                    ~np.asarray(
                        first_tier(
                            [b[..., j] for j in range(3)], o, blocks, n_pick=n_pick, none=len(nodes)
                        )[3]
                    )
                )
            )
            for b, o in zip(steps, ok)
        )
        assert falls[-1] < failed_first, n_pick  # the retry proves some of the failed chunks
        mask = valid.reshape(-1, 32)
        for g, want in zip(got, full):
            np.testing.assert_array_equal(g[mask], np.asarray(want)[mask])
    assert falls[0] > falls[1] > falls[2], falls  # more candidates prove more chunks


def test_block_search_with_fewer_than_two_active_nodes_is_not_proved():
    nodes = jnp.asarray(np.eye(3, dtype=np.float32))
    active = jnp.asarray([True, False, False])
    planes = [jnp.zeros((1, 4)) + j for j in range(3)]
    blocks = node_blocks(nodes, active)
    *_, proved = two_nearest_indexed(planes, jnp.ones((1, 4), bool), blocks, n_pick=1, none=3)
    assert not bool(proved[0])


def test_hilbert_codes_visit_face_neighbours_in_turn():
    grid = np.stack(np.meshgrid(*[np.arange(8, dtype=np.uint32)] * 3, indexing="ij"), -1)
    cells = grid.reshape(-1, 3)
    codes = np.asarray(hilbert_codes([jnp.asarray(cells[:, k]) for k in range(3)], bits=3))
    assert sorted(codes.tolist()) == list(range(512))  # a bijection onto 0 .. 511
    walk = cells[np.argsort(codes)].astype(int)
    np.testing.assert_array_equal(np.abs(np.diff(walk, axis=0)).sum(axis=1), 1)


def test_learn_with_candidates_equals_full_search_on_a_real_frame(data_dir):
    from jaxgng.baselines import voxel_downsample
    from jaxgng.io import read_cloud

    cloud = read_cloud(data_dir / "clouds/7scenes_redkitchen/frame-000999.ply")
    nodes = voxel_downsample(cloud, 0.06)[:2000]  # about 2000 nodes spread like a map's
    m = 2000
    weights = np.zeros((m, 6), np.float32)
    weights[: len(nodes)] = nodes
    weights[len(nodes) - 20 : len(nodes)] = weights[:20]  # exact ties between far-apart slots
    active = np.arange(m) < len(nodes)
    rng = np.random.default_rng(0)
    edges = np.zeros((m, m), bool)
    pairs = rng.integers(0, len(nodes), (3000, 2))
    edges[pairs[:, 0], pairs[:, 1]] = edges[pairs[:, 1], pairs[:, 0]] = True
    np.fill_diagonal(edges, False)
    state = jaxgng.GNGState(
        weights=jnp.asarray(weights),
        error=jnp.zeros(m),
        active=jnp.asarray(active),
        edges=jnp.asarray(edges),
        fresh=jnp.zeros(m, bool),
    )
    batch = jnp.asarray(cloud[rng.choice(len(cloud), 32768, replace=False)])
    valid = jnp.ones(len(batch), bool)
    batch = batch[spatial_order(batch[:, :3], valid)]
    cfg = jaxgng.GNGConfig()
    fast = jax.jit(learn, static_argnames="cfg")(state, batch, valid, cfg=cfg)
    full = jax.jit(learn, static_argnames="cfg")(
        state, batch, valid, cfg=dataclasses.replace(cfg, candidates=0)
    )
    chunks = len(batch) // SEARCH_CHUNK
    assert int(fast.full_searches) < chunks // 2  # the proof works for most chunks ...
    assert int(full.full_searches) == len(batch) // cfg.chunk_size
    for name in ("delta_winner", "delta_neighbour", "count_winner", "count_neighbour", "error"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(full, name), err_msg=name)
    np.testing.assert_array_equal(fast.pair_edges, full.pair_edges)


def test_each_start_is_drawn_from_the_farthest_remaining_points():
    """Eq. 7: start t is one of the B remaining points farthest from start t - 1."""
    points = sheet(3, 4003)
    cfg = jaxgng.GNGConfig(max_nodes=64, n_starts=8, n_phases=3)
    state, labels, per_region = initialise(
        jnp.asarray(points), jnp.ones(len(points), bool), jax.random.key(7), cfg
    )
    labels, b = np.asarray(labels), int(per_region)
    w = np.asarray(state.weights)[:, :3]
    for t in range(1, cfg.n_starts):
        remaining = np.flatnonzero(labels >= t)  # not yet in a region when start t was drawn
        dist = np.linalg.norm(points[remaining] - w[2 * (t - 1)], axis=1)
        farthest = remaining[np.argsort(dist, kind="stable")[-b:]]
        assert any(np.array_equal(points[i], w[2 * t]) for i in farthest), t


def test_farthest_k_matches_a_sort_and_pick_stays_among_candidates():
    rng = np.random.default_rng(1)
    dist = rng.integers(0, 30, 500).astype(np.float32)  # ties
    remaining = rng.uniform(size=500) < 0.7
    k = 40
    # The k farthest of the remaining points, as initialise takes them: the complement of the
    # n_left - k nearest, so ties go the same way as in smallest_k_mask.
    n_left = int(remaining.sum())
    masked = jnp.where(jnp.asarray(remaining), jnp.asarray(dist), jnp.inf)
    got = ~np.asarray(smallest_k_mask(masked, jnp.int32(n_left - k)))
    idx = np.flatnonzero(remaining)
    near_first = idx[np.argsort(dist[idx], kind="stable")]
    want = np.zeros(500, bool)
    want[near_first[len(idx) - k :]] = True
    np.testing.assert_array_equal(got & remaining, want)
    # A zero ticket (probability 2^-32 per point) must not pick a non-candidate.
    candidates = np.zeros(500, bool)
    candidates[[17, 300]] = True
    zero = jnp.zeros(500, jnp.uint32)
    assert int(pick_candidate(jnp.asarray(candidates), zero)) == 17
    tickets = jnp.asarray(rng.integers(0, 2**32, 500, dtype=np.uint64).astype(np.uint32))
    assert candidates[int(pick_candidate(jnp.asarray(candidates), tickets))]


def test_inactive_deletion_happens_in_one_update_of_ten():
    """Eq. 29 runs with probability 0.1: count it over 2000 independent updates."""
    rng = np.random.default_rng(0)
    m = 16
    weights = np.c_[rng.uniform(size=(m, 3)), np.zeros((m, 3))].astype(np.float32)
    edges = np.eye(m, k=1, dtype=bool) | np.eye(m, k=-1, dtype=bool)
    state = jaxgng.GNGState(
        weights=jnp.asarray(weights),
        error=jnp.zeros(m),
        active=jnp.ones(m, bool),
        edges=jnp.asarray(edges),
        fresh=jnp.zeros(m, bool),
    )
    cfg = jaxgng.GNGConfig(max_nodes=m, n_starts=2, n_phases=2)
    batch = jnp.asarray(np.repeat(weights[:8], 5, axis=0))  # nodes 8..15 win nothing
    acc = learn(state, batch, jnp.ones(len(batch), bool), cfg)
    keys = jax.random.split(jax.random.key(0), 2000)
    n_left = jax.jit(jax.vmap(lambda k: update(state, acc, k, cfg).n_active()))(keys)
    never = int(
        update(state, acc, keys[0], dataclasses.replace(cfg, prune_probability=0.0)).n_active()
    )
    always = int(
        update(state, acc, keys[0], dataclasses.replace(cfg, prune_probability=1.0)).n_active()
    )
    assert always < never
    assert set(np.unique(np.asarray(n_left)).tolist()) == {always, never}
    deleted = np.asarray(n_left) == always
    # Binomial(2000, 0.1): sd 0.0067, so +-0.025 is 3.7 sd.
    assert abs(deleted.mean() - 0.1) < 0.025, deleted.mean()


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_small_cloud_reaches_max_nodes():
    """10 points per node, 64 groups: the first phases hold fewer points than nodes."""
    points = sheet(0, 2000)
    cfg = jaxgng.GNGConfig(max_nodes=200, n_starts=5, n_phases=6, chunk_size=128)
    paper = dataclasses.replace(cfg, min_batch_ratio=0.0)
    with pytest.warns(UserWarning, match="of max_nodes=200"):
        _, short = jaxgng.fit(points, seed=2, config=paper, return_info=True)
    # eq. 26-27 on a 31-point batch cut it back (7 of seeds 0-7 stop short, at 26-177 nodes)
    assert not bool(short.reached_capacity)
    for seed in (1, 2):
        state, info = jaxgng.fit(points, seed=seed, config=cfg, return_info=True)
        assert bool(info.reached_capacity) and int(state.n_active()) == 200


def test_a_batch_too_small_for_the_map_is_not_learned():
    from jaxgng.gng import fitting

    points = jnp.asarray(sheet(4, 3200))
    # 10 initial nodes; phase 1 holds 5 * 10 = 50 points, fewer than 6 per node.
    cfg = jaxgng.GNGConfig(
        max_nodes=200, n_starts=5, n_phases=6, chunk_size=128, min_batch_ratio=6.0
    )
    key = jax.random.key(0)
    points, _, state, labels, per_region = fitting._start_jit(
        points, jnp.ones(3200, bool), key, cfg=cfg
    )
    rows = fitting._shuffle_jit(labels, per_region, key, 1, cfg=cfg)
    after = fitting._phase_jit(state, points, rows, per_region, key, 1, phase=1, cfg=cfg)
    for a, b in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(a, b)
    learned = fitting._phase_jit(
        state,
        points,
        rows,
        per_region,
        key,
        1,
        phase=1,
        cfg=dataclasses.replace(cfg, min_batch_ratio=0.0),
    )
    assert not np.array_equal(np.asarray(learned.weights), np.asarray(state.weights))


@pytest.mark.parametrize("partitionable", [True, False])
def test_shuffle_of_a_padded_cloud_equals_the_cloud_alone(partitionable):
    """No random draw has the cloud's shape, so padding never changes the shuffle, whatever
    JAX's threefry mode."""
    # 4 regions of 240 points and 40 left over (label 4), in random order
    labels = np.random.default_rng(0).permutation(np.repeat(np.arange(5), [240] * 4 + [40]))
    labels = jnp.asarray(labels.astype(np.int32))
    padded = jnp.concatenate([labels, jnp.full(280, 4, jnp.int32)])
    key = jax.random.key(3)
    before = jax.config.jax_threefry_partitionable
    jax.config.update("jax_threefry_partitionable", partitionable)
    try:
        alone = np.asarray(shuffle_regions(labels, jnp.int32(240), key, 4))
        np.testing.assert_array_equal(shuffle_regions(padded, jnp.int32(240), key, 4)[:1000], alone)
    finally:
        jax.config.update("jax_threefry_partitionable", before)
    # Region by region, each a permutation of its own points, the leftovers last.
    np.testing.assert_array_equal(np.sort(alone), np.arange(1000))
    assert (np.diff(np.asarray(labels)[alone]) >= 0).all()


def test_region_permutation_is_a_permutation_and_depends_on_the_key():
    from jaxgng.gng.batches import region_permutation

    for n in (1, 2, 3, 255, 256, 257, 5000):
        values = jnp.arange(n, dtype=jnp.uint32)
        words = [
            jnp.broadcast_to(jax.random.bits(jax.random.key(s), (4,), jnp.uint32), (n, 4))
            for s in (0, 1)
        ]
        first, second = (np.asarray(region_permutation(values, jnp.int32(n), w)) for w in words)
        np.testing.assert_array_equal(np.sort(first), np.arange(n))
        if n >= 256:
            assert (first != second).mean() > 0.9
            # close to uniform: a value's image is spread over the range, not near itself
            assert abs(np.corrcoef(np.arange(n), first)[0, 1]) < 0.1


CACHE_PROBE = """
import hashlib, jax, jaxgng, numpy as np
events = []
jax.monitoring.register_event_listener(lambda e, **k: events.append(e))
rng = np.random.default_rng(0)
cloud = rng.uniform(size=(1500, 3)).astype(np.float32)
state = jaxgng.fit(cloud, seed=0, config=jaxgng.GNGConfig(max_nodes=48, n_starts=4, n_phases=2))
digest = hashlib.sha256(b"".join(np.asarray(leaf).tobytes() for leaf in jax.tree.leaves(state)))
print(jaxgng.compilation_cache_dir, events.count("/jax/compilation_cache/cache_hits"),
      events.count("/jax/compilation_cache/cache_misses"), digest.hexdigest())
"""


def test_a_second_process_compiles_nothing(tmp_path):
    env = {**__import__("os").environ, "JAXGNG_CACHE_DIR": str(tmp_path / "xla")}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    stored = tmp_path / "xla" / "jaxgng-programs"

    def run():
        out = subprocess.run(
            [sys.executable, "-c", CACHE_PROBE], env=env, capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr[-3000:]
        folder, hits, misses, digest = out.stdout.split()[-4:]
        return folder, int(hits), int(misses), digest

    folder, hits, misses, digest = run()
    assert folder == str(tmp_path / "xla") and misses > 0 and hits == 0
    programs = sorted(stored.glob("*.jaxexport"))
    assert {p.name.split("-")[0] for p in programs} == {"order", "initialise", "shuffle", "phase"}
    before = {p: p.stat().st_mtime_ns for p in programs}
    folder, hits, misses, again = run()
    # The second process reads the stored programs (none written again) and compiles nothing.
    assert misses == 0 and hits > 0 and again == digest
    assert {p: p.stat().st_mtime_ns for p in stored.glob("*.jaxexport")} == before
    env["JAXGNG_CACHE_DIR"] = "off"
    folder, hits, misses, plain = run()
    assert folder == "None" and plain == digest  # the plain jit gives the same map


@pytest.fixture
def program_store(tmp_path, monkeypatch):
    """Programs stored in ``tmp_path``, none loaded in memory; ``use(folder or None)`` moves
    the store (None: plain jit) and forgets what was loaded."""
    from jaxgng._compile import programs
    from jaxgng.analysis import assign as assignment
    from jaxgng.gng import fitting

    stored = [
        value
        for module in (fitting, assignment)
        for value in vars(module).values()
        if isinstance(value, programs.StoredProgram)
    ]

    def forget():
        for program in stored:
            program._loaded.clear()
            program._failed = False

    def use(folder):
        monkeypatch.setattr(programs, "program_dir", lambda: folder)
        forget()

    use(tmp_path)
    yield use
    forget()


def test_stored_programs_give_the_plain_jit_maps_and_survive_damage(program_store, tmp_path):
    config = jaxgng.GNGConfig(max_nodes=48, n_starts=4, n_phases=2)
    cloud = np.random.default_rng(3).uniform(size=(1500, 3)).astype(np.float32)
    program_store(None)
    reference = jaxgng.fit(cloud, seed=1, config=config)  # plain jit
    nodes = jaxgng.export_graph(reference)[0]
    assigned = jaxgng.assign(cloud, nodes)
    program_store(tmp_path)
    stored = jaxgng.fit(cloud, seed=1, config=config)
    jax.tree.map(np.testing.assert_array_equal, jaxgng.assign(cloud, nodes), assigned)
    files = sorted(tmp_path.glob("*.jaxexport"))
    names = sorted(path.name.split("-")[0] for path in files)
    # the start (order, initialise), shuffle, one phase program for all phases, and assign's
    # search of >= 1 tier: each prepared once, the prefetched ones under the same key
    assert "search_groups" in names
    for name in ("order", "initialise", "shuffle", "phase"):
        assert names.count(name) == 1, names
    jax.tree.map(np.testing.assert_array_equal, stored, reference)
    for path in files:  # a damaged file is exported again, never trusted
        path.write_bytes(b"not a program")
    program_store(tmp_path)
    jax.tree.map(np.testing.assert_array_equal, jaxgng.fit(cloud, seed=1, config=config), reference)
    jax.tree.map(np.testing.assert_array_equal, jaxgng.assign(cloud, nodes), assigned)
    assert all(path.stat().st_size > 1000 for path in files)
    assert not list(tmp_path.glob(".*.tmp"))


def test_prefetched_programs_are_prepared_once_and_give_the_jit_result(tmp_path, monkeypatch):
    from concurrent.futures import Future

    from jaxgng._compile import programs

    def scaled(x, offset, power: int):
        return (x**power).sum() + offset

    program = programs.StoredProgram(scaled, "test_scaled", static_argnames=("power",))
    prepared = []
    real_prepare = programs.StoredProgram._prepare

    def counted(self, memo, dynamic, statics, folder):
        prepared.append(statics["power"])
        return real_prepare(self, memo, dynamic, statics, folder)

    monkeypatch.setattr(programs.StoredProgram, "_prepare", counted)
    monkeypatch.setattr(programs, "program_dir", lambda: None)
    x = jnp.arange(6, dtype=jnp.float32)
    program.prefetch(x, 1.0, power=2)  # programs not stored: nothing to prepare
    assert not program._loaded and not prepared
    expected = {power: program.jitted(x, 1.0, power=power) for power in (2, 3)}

    monkeypatch.setattr(programs, "program_dir", lambda: tmp_path)
    for power in (2, 3, 2):
        program.prefetch(x, 1.0, power=power)
    assert len(program._loaded) == 2  # the repeated prefetch is not submitted again
    for pending in list(program._loaded.values()):
        if isinstance(pending, Future):
            pending.result()  # they run on other threads
    assert sorted(prepared) == [2, 3]
    for power in (2, 3):
        assert program(x, 1.0, power=power) == expected[power]
        assert program(x + 1, 2.0, power=power) == program.jitted(x + 1, 2.0, power=power)
    assert sorted(prepared) == [2, 3]  # the calls used the prefetched programs
    assert not any(isinstance(v, Future) for v in program._loaded.values())
    assert len(list(tmp_path.glob("test_scaled-*.jaxexport"))) == 2


def test_new_programs_compile_one_at_a_time_stored_ones_load_side_by_side(tmp_path, monkeypatch):
    import threading
    import time

    from jaxgng._compile import programs

    def scaled(x, offset, power: int):
        return (x**power).sum() + offset

    monkeypatch.setattr(programs, "program_dir", lambda: tmp_path)
    running, most = [0], [0]
    guard = threading.Lock()
    real_compile = programs.StoredProgram._compile

    def watched(loaded, args):
        with guard:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.2)  # long enough for the pool's other thread to start its own
        try:
            return real_compile(loaded, args)
        finally:
            with guard:
                running[0] -= 1

    monkeypatch.setattr(programs.StoredProgram, "_compile", staticmethod(watched))
    x = jnp.arange(6, dtype=jnp.float32)
    powers = (2, 3, 4)
    first = programs.StoredProgram(scaled, "test_serial", static_argnames=("power",))
    for power in powers:
        first.prefetch(x, 1.0, power=power)
    results = [first(x, 1.0, power=power) for power in powers]
    assert most[0] == 1  # nothing was stored: compiled one after another
    assert len(list(tmp_path.glob("test_serial-*.jaxexport"))) == len(powers)

    most[0] = 0
    later = programs.StoredProgram(
        scaled, "test_serial", static_argnames=("power",)
    )  # a new process
    for power in powers:
        later.prefetch(x, 1.0, power=power)
    assert [later(x, 1.0, power=power) for power in powers] == results
    assert most[0] == min(len(powers), programs._pool()._max_workers)


def test_a_program_that_cannot_be_stored_falls_back_to_jit(program_store, monkeypatch):
    from jax import export

    def refuse(*args, **kwargs):
        raise ImportError("Please install 'flatbuffers'")

    monkeypatch.setattr(export, "export", refuse)
    config = jaxgng.GNGConfig(max_nodes=48, n_starts=4, n_phases=2)
    cloud = np.random.default_rng(3).uniform(size=(1500, 3)).astype(np.float32)
    with pytest.warns(UserWarning, match="flatbuffers"):
        state = jaxgng.fit(cloud, seed=1, config=config)
    assert int(state.n_active()) > 2
