"""Fast MS-DBL-GNG end to end: checks at the API edge, jitted phases, epochs, several cameras."""

from __future__ import annotations

import dataclasses
import functools
import os
import threading
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng._compile.buckets import bucket_length
from jaxgng._compile.programs import StoredProgram
from jaxgng._util import threefry
from jaxgng._util.checks import check_points
from jaxgng._util.curves import INVALID_CODE, order_codes
from jaxgng._util.open3d import as_points
from jaxgng._util.origin import choose_origin, is_far, rebase, shift, state_origin
from jaxgng._util.sorting import sort_pairs
from jaxgng.gng.batches import (
    permute_regions,
    phase_keys,
    phase_span,
    region_words,
)
from jaxgng.gng.cameras import camera_sharding, check_mesh, over_cameras
from jaxgng.gng.config import GNGConfig
from jaxgng.gng.continuation import (
    check_init,
    continued_epoch,
    continued_phases,
    curve_regions,
    refresh,
)
from jaxgng.gng.initialise import initialise, start_salts
from jaxgng.gng.learning import (
    grow,
    learn_rows,
    prune_drawn,
    slot_bounds,
    update_linked,
)
from jaxgng.gng.state import GNGState, empty_state, select

Progress = Callable[[dict], None]


@dataclasses.dataclass(frozen=True)
class FitInfo:
    """What a fit did, for logs and benchmarks (not needed to use the map).

    Attributes:
      epochs: i32[] or i32[C]: epochs run (passes over the L phases).
      nodes: i32[] or i32[C]: final node count.
      reached_capacity: bool[] or bool[C]: whether the final count reached ``max_nodes``.
      n_points: valid points per cloud, after dropping non-finite rows.
      n_learned: points each map learned from: ``n_points``, or ``GNGConfig.max_points`` for a
        cloud that held more (``sample_cloud``); None where not recorded.
    """

    epochs: np.ndarray
    nodes: np.ndarray
    reached_capacity: np.ndarray
    n_points: np.ndarray
    n_learned: np.ndarray | None = None


# --- one cloud, pure and unbatched: the units that fit vmaps and jits ------------------------


# The sorts of a fit run between its programs (``sorting.sort_pairs``: numpy's sort on the host
# on CPU, where XLA's is 5-10x slower), so each program ends where a sort begins: ``_codes``
# gives the cloud's Hilbert keys, ``_arrange`` the cloud in their order, ``_initialise`` the
# regions' labels, ``_shuffle`` the epoch's phase keys. ``_in_curve_order``, ``_start_jit`` and
# ``_epoch_inputs`` put them together.


def _codes(points, valid):
    """u32[D]: the keys that put the cloud in Hilbert order, valid rows first
    (``curves.order_codes``), sorted by ``_in_curve_order``.

    Sorting the cloud once lets every phase put its mini-batch in Hilbert order with a sort of
    indices (``batches.phase_rows``), which the candidate winner search needs.
    """
    return order_codes(points[:, :3], valid)


def _arrange(points, valid, order, n_regions: int):
    """The cloud in ``order`` (i32[D], its Hilbert order), and the regions a continued fit
    learns by.

    The regions (``continuation.curve_regions``) are consecutive runs of the sorted cloud, so
    their ``batches.region_order`` is the index order itself; a fresh fit replaces them by the
    initialisation's.

    Returns:
      points f32[D, F], valid bool[D], the region order i32[D] and the region size i32[].
    """
    points, valid = points[order], valid[order]
    _, per_region = curve_regions(valid, n_regions)
    return points, valid, jnp.arange(points.shape[0], dtype=jnp.int32), per_region


def _initialise(points, valid, salts, cfg: GNGConfig):
    """The initial map, each point's region and the region size of a cloud in Hilbert order
    (Alg. 1). ``salts`` u32[n_starts] from ``_randoms``. ``_start_jit`` sorts the labels into
    the region order (``batches.region_order``) once; each epoch only permutes it."""
    return initialise(points, valid, None, cfg, salts=salts)


def _epoch_keys(key, epoch):
    """Keys of one epoch: the region shuffle, then one per update."""
    epoch_key = jax.random.fold_in(jax.random.split(key)[1], epoch)
    return jax.random.split(epoch_key, 2)


def _randoms(key, epoch, cfg: GNGConfig):
    """Every random number a fit draws from ``key`` for the start and for epoch ``epoch``.

    One small program draws them all, so that no large program holds a threefry call site:
    each one is a large kernel to compile (a program of the shuffle's key derivations alone
    compiled in 0.46 s, the phase program's in 0.28 s, the initialisation's in 0.18 s;
    2026-12-24, the 2-core CPU VM). The draws are those the programs made themselves, bit for
    bit. A fit computes the same numbers with numpy where it can (``_draws``), and runs this
    program only for keys ``threefry`` does not reproduce.

    Returns:
      salts: u32[n_starts] the initialisation's (``initialise.start_salts``), the same every
        epoch; words: u32[n_starts, 4] the epoch's region shuffle (``batches.region_words``);
        prune: bool[n_phases, learnings_per_phase] whether each update of the epoch deletes
        the nodes that won no point (eq. 29, probability ``prune_probability``).
    """
    init_key, _ = jax.random.split(key)
    shuffle_key, update_key = _epoch_keys(key, epoch)
    draw = lambda step: prune_drawn(jax.random.fold_in(update_key, step), cfg)  # noqa: E731
    prune = jax.vmap(jax.vmap(draw))(jnp.asarray(_update_steps(cfg)))
    return (
        start_salts(init_key, cfg.n_starts),
        region_words(shuffle_key, cfg.n_starts),
        prune,
    )


def _update_steps(cfg: GNGConfig) -> np.ndarray:
    """i32[n_phases, learnings_per_phase]: what each update's key is folded from, its phase
    (1-based) and learning, as the phases count."""
    phases = np.arange(1, cfg.n_phases + 1, dtype=np.int32)[:, None]
    return phases * cfg.learnings_per_phase + np.arange(cfg.learnings_per_phase, dtype=np.int32)


def _randoms_on_host(key, epoch: int, cfg: GNGConfig):
    """``_randoms`` in numpy (``_util.threefry``), for one key or a batch [C]: the same bits,
    and nothing to compile (the program took 0.9 s to compile in a new process; 2026-12-24,
    the 2-core CPU VM)."""
    words = threefry.key_words(key)

    def axes(k, n):  # the key's words against n more axes of draws
        return tuple(w.reshape(w.shape + (1,) * n) for w in k)

    init_key, second = threefry.split(words)
    shuffle_key, update_key = threefry.split(threefry.fold_in(second, np.uint32(epoch)))
    steps = _update_steps(cfg).astype(np.uint32)
    prune = threefry.uniform(threefry.fold_in(axes(update_key, 2), steps))
    starts = np.arange(cfg.n_starts, dtype=np.uint32)
    return (
        threefry.bits(threefry.fold_in(axes(init_key, 1), starts), ()),
        threefry.bits(shuffle_key, (cfg.n_starts, 4)),
        prune < np.float32(cfg.prune_probability),
    )


def _draws(programs, key, epoch: int, cfg: GNGConfig, **statics):
    """``_randoms``'s (salts, words, prune) of ``key`` (one key, or [C] for ``_BATCH``): in
    numpy where ``threefry.usable``, placed as the key is; else by the program."""
    if not threefry.usable(key):
        return programs.randoms(key, epoch, cfg=cfg, **statics)
    return tuple(jax.device_put(a, key.sharding) for a in _randoms_on_host(key, epoch, cfg))


def _shuffle(regions, per_region, words, cfg: GNGConfig):
    """The epoch's region order (``batches.permute_regions``) and its phase keys (u32[D],
    ``batches.phase_keys``), from the region order (``batches.region_order``) of the
    initialisation or of ``_arrange`` and the epoch's ``words`` (``_randoms``): sorted by key
    (``_epoch_inputs``), the order gives the rows of every phase (``batches.phase_rows``)."""
    order = permute_regions(regions, per_region, words)
    return phase_keys(order, per_region, cfg), order


def _phase(state, points, rows, per_region, prune, epoch, phase, cfg: GNGConfig):
    """One learning phase: its mini-batch learned ``learnings_per_phase`` times (Alg. 2).

    ``epoch`` and ``phase`` are traced: one program serves every phase of every epoch, as the
    mini-batch is a run of ``rows`` (``batches.phase_span``) whose length is a number, not a
    shape. The neighbour product covers the smallest of ``learning.product_slots`` that
    bounds this learning's slots (``slot_bounds``): a switch inside the one learning.
    ``prune`` bool[n_phases, learnings_per_phase]: the epoch's deletions (``_randoms``).
    """
    start, length = phase_span(phase, per_region, cfg)
    # Slot bounds per [epoch][phase][learning]; the last row, all M, serves every later epoch.
    table = slot_bounds(cfg)
    table.append([[cfg.max_nodes] * cfg.learnings_per_phase] * cfg.n_phases)
    bounds = jnp.asarray(table, jnp.int32)[jnp.minimum(epoch - 1, len(table) - 1), phase - 1]
    # GNGConfig.min_batch_ratio: a batch too small for the map is not learned.
    n_batch = length.astype(jnp.float32)

    def learning(repeat, state):
        # A loop, not an unrolled sequence, so each phase compiles its step once.
        def step(state):
            acc = learn_rows(state, points, rows, start, length, cfg, bound=bounds[repeat])
            state, linked = update_linked(state, acc, prune[phase - 1, repeat], cfg)
            return grow(state, cfg, linked)

        large = n_batch >= cfg.min_batch_ratio * state.n_active().astype(jnp.float32)
        return lax.cond(large, step, lambda state: state, state)

    return lax.fori_loop(0, cfg.learnings_per_phase, learning, state)


# Stored programs: a later process reads them instead of tracing them again (programs.py).
_codes_jit = StoredProgram(_codes, "codes")
_arrange_jit = StoredProgram(_arrange, "arrange", static_argnames=("n_regions",))
_randoms_jit = StoredProgram(_randoms, "randoms", static_argnames=("cfg",))
_initialise_jit = StoredProgram(_initialise, "initialise", static_argnames=("cfg",))
_shuffle_jit = StoredProgram(_shuffle, "shuffle", static_argnames=("cfg",))
_phase_jit = StoredProgram(_phase, "phase", static_argnames=("cfg",))


@dataclasses.dataclass(frozen=True)
class _Programs:
    """The programs of a fit: ``fit``'s (``_SINGLE``) or the batched ones of ``fit_batch``
    (``_BATCH``, which take the ``mesh`` as a static argument)."""

    codes: StoredProgram
    arrange: StoredProgram
    randoms: StoredProgram
    initialise: StoredProgram
    shuffle: StoredProgram
    phase: StoredProgram


_SINGLE = _Programs(
    _codes_jit, _arrange_jit, _randoms_jit, _initialise_jit, _shuffle_jit, _phase_jit
)


def _epoch_inputs(
    regions, per_region, key, epoch, cfg: GNGConfig, programs: _Programs = _SINGLE, **statics
):
    """``(rows, prune)`` of one epoch: its draws (``_randoms``), then its rows (``_shuffle``'s
    order sorted by its phase keys).

    ``programs``: ``fit``'s by default; ``fit_batch``'s batched ones (``_BATCH``) take C keys
    and the ``mesh`` in ``statics``.
    """
    _, words, prune = _draws(programs, key, epoch, cfg, **statics)
    keys, order = programs.shuffle(regions, per_region, words, cfg=cfg, **statics)
    return sort_pairs(keys, order, cfg.n_phases + 1), prune


def _in_curve_order(points, valid, n_regions: int, programs: _Programs = _SINGLE, **statics):
    """``_arrange``'s cloud in Hilbert order, its curve regions and their size: the keys of
    ``_codes``, sorted with their row (``sorting.sort_pairs``; equal keys keep the row order).
    """
    order = sort_pairs(programs.codes(points, valid, **statics), None, INVALID_CODE)
    return programs.arrange(points, valid, order, n_regions=n_regions, **statics)


@functools.cache
def _draw_shapes(cfg: GNGConfig, lead: tuple[int, ...] = ()):
    """``jax.ShapeDtypeStruct``s of ``_randoms``'s (salts, words, prune), with ``lead`` axes
    (the cameras) in front: what the programs that take the draws are prepared for."""
    shapes = jax.eval_shape(functools.partial(_randoms, cfg=cfg), jax.random.key(0), 1)
    return tuple(jax.ShapeDtypeStruct((*lead, *a.shape), a.dtype) for a in shapes)


def _start_jit(points, valid, key, cfg: GNGConfig):
    """A fresh fit's start: the cloud in Hilbert order, its initial map, its region order
    (``batches.region_order``) and region size."""
    return _start(points, valid, key, cfg, _SINGLE)


def _start(points, valid, key, cfg: GNGConfig, programs: _Programs, **statics):
    """``_start_jit`` by ``programs`` (see ``_epoch_inputs``)."""
    _prefetch_start(programs, points, valid, key, cfg, **statics)
    points, valid, _, _ = _in_curve_order(points, valid, cfg.n_starts, programs, **statics)
    _prefetch_learning(programs, points, cfg, **statics)
    salts, _, _ = _draws(programs, key, 1, cfg, **statics)
    state, labels, per_region = programs.initialise(points, valid, salts, cfg=cfg, **statics)
    return points, valid, state, sort_pairs(labels, None, cfg.n_starts), per_region


def _prefetch_start(programs, points, valid, key, cfg, fresh: bool = True, **statics) -> None:
    """Prepare the start's programs (``StoredProgram.prefetch``): the sorted cloud has the
    input's shapes, so all of them can be prepared alongside; the initialisation's only for a
    ``fresh`` fit, the draws' only where numpy cannot make them (``_draws``)."""
    programs.codes.prefetch(points, valid, **statics)
    if not threefry.usable(key):
        programs.randoms.prefetch(key, 1, cfg=cfg, **statics)
    programs.arrange.prefetch(points, valid, _rows_shape(points), n_regions=cfg.n_starts, **statics)
    if fresh:
        salts = _draw_shapes(cfg, points.shape[:-2])[0]
        programs.initialise.prefetch(points, valid, salts, cfg=cfg, **statics)


def _rows_shape(points) -> jax.ShapeDtypeStruct:
    """i32[..., D]: an array of row indices of ``points`` f32[..., D, F], as a shape."""
    return jax.ShapeDtypeStruct(points.shape[:-1], jnp.int32)


@functools.cache
def _state_shapes(cfg: GNGConfig, n_features: int, lead: tuple[int, ...] = ()):
    """A map's ``jax.ShapeDtypeStruct``s, with ``lead`` axes in front (traced once, not per fit)."""
    state = jax.eval_shape(lambda: empty_state(cfg.max_nodes, n_features))
    return jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct((*lead, *a.shape), a.dtype), state)


def _prefetch_learning(programs: _Programs, points, cfg: GNGConfig, **statics) -> None:
    """Prepare an epoch's two programs (``programs.StoredProgram.prefetch``) from shapes alone.

    They are needed once the map is initialised; preparing them now reads them from the
    cache side by side with the start's programs (or queues their compilation behind them).
    ``points`` f32[..., D, F] gives the shapes (its leading axis, if any, the cameras).
    """
    lead = points.shape[:-2]  # () for one cloud, (C,) for a batch
    rows = _rows_shape(points)
    per_region = jax.ShapeDtypeStruct(lead, jnp.int32)
    state = _state_shapes(cfg, points.shape[-1], lead)
    _, words, prune = _draw_shapes(cfg, lead)
    programs.shuffle.prefetch(rows, per_region, words, cfg=cfg, **statics)
    extra = (jax.ShapeDtypeStruct(lead, bool),) if lead else ()  # fit_batch's ``done``
    programs.phase.prefetch(
        state, points, rows, per_region, prune, 1, *extra, 1, cfg=cfg, **statics
    )


# The batched units. Each applies the one-cloud unit to every camera (``_each_camera``) and,
# given a mesh, runs per device on its own block of cameras (``over_cameras``). The mesh is
# static: one compiled program per mesh.


def _each_camera(fn, in_axes):
    """``fn`` over the leading camera axis of the arguments whose ``in_axes`` entry is 0.

    On CPU (over a mesh of CPU devices: without one, ``fit_batch`` runs ``fit``'s programs
    per camera instead) a ``lax.map``: the cameras run one after the other inside one program,
    each with the unbatched code of ``fit`` (XLA:CPU gains nothing from vectorising these
    loops across cameras, and its batched scatters and gathers are slower: ``jax.vmap`` made
    one camera of a batch cost 1.4-1.9x a ``fit``: 2026-12-14, commit 958ccf1, the 2-core CPU
    VM; see docs/scale.md). On accelerators a
    ``jax.vmap``, which fills the wide hardware with every camera at once. Decided at trace
    time.
    """
    if jax.default_backend() != "cpu":
        return jax.vmap(fn, in_axes=in_axes)

    def mapped(*args):
        mapped_args = tuple(a for a, axis in zip(args, in_axes) if axis == 0)

        def one(xs):
            xs = iter(xs)
            return fn(*(next(xs) if axis == 0 else a for a, axis in zip(args, in_axes)))

        return lax.map(one, mapped_args)

    return mapped


def _codes_cameras(points, valid, mesh=None):
    return over_cameras(_each_camera(_codes, (0, 0)), mesh, (True, True))(points, valid)


def _arrange_cameras(points, valid, order, n_regions, mesh=None):
    arrange = _each_camera(functools.partial(_arrange, n_regions=n_regions), (0, 0, 0))
    return over_cameras(arrange, mesh, (True, True, True))(points, valid, order)


def _randoms_cameras(keys, epoch, cfg, mesh=None):
    draw = _each_camera(functools.partial(_randoms, cfg=cfg), (0, None))
    return over_cameras(draw, mesh, (True, False))(keys, epoch)


def _initialise_cameras(points, valid, salts, cfg, mesh=None):
    start = _each_camera(functools.partial(_initialise, cfg=cfg), (0, 0, 0))
    return over_cameras(start, mesh, (True, True, True))(points, valid, salts)


def _shuffle_cameras(regions, per_region, words, cfg, mesh=None):
    shuffle = _each_camera(functools.partial(_shuffle, cfg=cfg), (0, 0, 0))
    return over_cameras(shuffle, mesh, (True, True, True))(regions, per_region, words)


def _phase_cameras(state, points, rows, per_region, prune, epoch, done, phase, cfg, mesh=None):
    def phase_one(state, points, rows, per_region, prune, epoch, done, phase):
        # A camera that has finished keeps its map, so it never depends on its batch-mates.
        new = _phase(state, points, rows, per_region, prune, epoch, phase, cfg=cfg)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, new)

    phase_all = _each_camera(phase_one, (0, 0, 0, 0, 0, None, 0, None))
    batched = (True, True, True, True, True, False, True, False)
    return over_cameras(phase_all, mesh, batched)(
        state, points, rows, per_region, prune, epoch, done, phase
    )


_codes_batch = StoredProgram(_codes_cameras, "codes_batch", static_argnames=("mesh",))
_arrange_batch = StoredProgram(
    _arrange_cameras, "arrange_batch", static_argnames=("n_regions", "mesh")
)
_randoms_batch = StoredProgram(_randoms_cameras, "randoms_batch", static_argnames=("cfg", "mesh"))
_initialise_batch = StoredProgram(
    _initialise_cameras, "initialise_batch", static_argnames=("cfg", "mesh")
)
_shuffle_batch = StoredProgram(_shuffle_cameras, "shuffle_batch", static_argnames=("cfg", "mesh"))
_phase_batch = StoredProgram(_phase_cameras, "phase_batch", static_argnames=("cfg", "mesh"))
_BATCH = _Programs(
    _codes_batch, _arrange_batch, _randoms_batch, _initialise_batch, _shuffle_batch, _phase_batch
)


def _start_batch(points, valid, keys, cfg: GNGConfig, mesh=None):
    """``_start_jit`` of every camera: ``keys`` [C], the arrays with a leading camera axis."""
    return _start(points, valid, keys, cfg, _BATCH, mesh=mesh)


def _fit_cloud(points, valid, key, cfg: GNGConfig, init=None, cloud=None, report=None):
    """One cloud's fit from its padded rows: the start (or ``init``), then epochs until full.

    ``fit``'s loop, run by ``fit`` and, one camera per call, by ``fit_batch`` on CPU.

    Args:
      points: f32[D, F] the centred cloud padded to its length; valid: bool[D].
      key: the fit's key. cfg: the config.
      init: a checked, centred map to continue (then ``cloud``, its f32[D_i, F] points, is
        what ``continuation.refresh`` judges it by); None for a fresh fit.
      report: called as ``report(state, epoch=, phase=, stage=)`` after the start and after
        every phase; None for no reports (and no host reads but the node count per epoch).

    Returns:
      ``(state, epochs)``: the map and the number of epochs run.
    """
    points, valid = jnp.asarray(points), jnp.asarray(valid)
    if init is None:
        points, valid, state, regions, per_region = _start_jit(points, valid, key, cfg=cfg)
    else:  # the old map, learning by Hilbert-order regions (continuation.curve_regions)
        # refreshed on another thread while this one sorts and shuffles the cloud (numpy and a
        # KD-tree there, XLA here: each lets the other run)
        refreshed = _on_a_thread(refresh, init, cloud)
        points, valid, regions, per_region = _in_curve_order(points, valid, cfg.n_starts)
        _prefetch_learning(_SINGLE, points, cfg)
        state = init
    phases = range(1, cfg.n_phases + 1) if init is None else continued_phases(cfg)
    if report is not None:
        report(state, epoch=0, phase=0, stage="initialised")
    epoch = 0
    for epoch in range(1, cfg.max_epochs + 1):
        number = epoch if init is None else continued_epoch(epoch, cfg)
        rows, prune = _epoch_inputs(regions, per_region, key, number, cfg)
        if init is not None and epoch == 1:
            state, _ = refreshed()
        inputs = (points, rows, per_region, prune, number)
        for phase in phases:  # one program for every phase
            state = _phase_jit(state, *inputs, phase, cfg=cfg)
            if report is not None:
                report(state, epoch=epoch, phase=phase, stage="phase")
        if int(_node_counts(state)) >= cfg.max_nodes:
            break
    return state, epoch


# --- the public entry points ------------------------------------------------------------------


def fit(
    points,
    *,
    seed: int | None = None,
    key: jax.Array | None = None,
    config: GNGConfig | None = None,
    progress: Progress | None = None,
    return_info: bool = False,
    bucket: bool = True,
    init: GNGState | None = None,
) -> GNGState | tuple[GNGState, FitInfo]:
    """Learn a Fast MS-DBL-GNG topological map of one point cloud.

    Args:
      points: f32[D, 3] xyz or f32[D, 6] xyz + rgb in [0, 1] (numpy or jax, any float dtype;
        computed in float32), or an ``open3d.geometry.PointCloud`` (its colours are used when
        it has them). Rows holding NaN or Inf are dropped with a warning. A cloud whose mean
        lies 256 m or more from the origin (survey, LiDAR and GIS coordinates) is moved by its
        mean rounded to whole metres, in float64, before the cast, and fitted there: the
        state keeps that ``origin`` and ``export_graph`` moves the nodes back, in float64
        (``jaxgng._util.origin``). Any other cloud is fitted where it is, as it always was.
        A cloud of more than ``config.max_points`` valid points (1,310,720 by default) is
        fitted on a random sample of that many of them (``sample_cloud``).
      seed: integer seed (default 0); or give ``key`` instead.
      key: a ``jax.random`` key.
      config: ``GNGConfig()`` by default (the paper's parameters).
      progress: called after the initialisation and after each phase with a dict
        (``epoch``, ``phase``, ``nodes``, ``stage``), e.g. to drive a progress bar.
      return_info: also return a ``FitInfo``.
      bucket: pad the cloud with masked rows to ``jaxgng._compile.buckets.bucket_length(D)`` (the
      next
        ``2^k * {1, 1.25, 1.5, 1.75}``), so that clouds of other sizes in the same bucket reuse
        the compiled programs. The padding does not change the map; ``False`` compiles for
        the exact size instead (up to 25 % fewer rows to compute, one compilation per size).
      init: continue from this map (a ``GNGState`` of one cloud, fitted with the same
        ``max_nodes`` and feature width) instead of the distributed initialisation: its nodes
        learn the new cloud, nodes where the cloud has no point fade by the deletion rule, and
        growth goes on up to ``max_nodes``. The regions of the balanced batches are runs of
        the new cloud's Hilbert order (``continuation.curve_regions``). Epochs run as
        in a fresh fit (at least one, until the map is full), each running only the phases
        ``L-3, L-2, L-2, L-1`` (``continuation.continued_phases``); nothing new is compiled. The map
        keeps its ``origin`` while the new cloud's mean lies within 256 m of it; a cloud
        farther away moves it to the new cloud's own origin (``jaxgng._util.origin``).

    Returns:
      The network (unbatched ``GNGState``); with ``return_info``, ``(state, info)``.

    A fit runs four jitted programs (the Hilbert sort, the initialisation, each epoch's shuffle,
    and one program for every phase), compiled once per (size bucket, feature count, config):
    a second fit of a cloud in the same bucket compiles nothing.
    """
    cfg = config if config is not None else GNGConfig()
    _check_config(cfg)
    cloud = prepare_points(points, cfg)
    key = _resolve_key(seed, key)
    n_points = len(cloud)
    cloud = sample_cloud(cloud, key, cfg)
    length = bucket_length(len(cloud)) if bucket else len(cloud)
    if init is not None:
        init = check_init(init, cfg, cloud.shape[1])
    cloud, origin, init = _centre(cloud, init, "points")
    padded, mask = pad_clouds([cloud], length=length)
    report = None if progress is None else functools.partial(_report, progress)
    state, epoch = _fit_cloud(padded[0], mask[0], key, cfg, init, cloud, report)
    nodes = _node_counts(state)
    _warn_short(nodes, cfg)
    if origin is not None:
        state = dataclasses.replace(state, origin=jnp.asarray(origin, jnp.float32))
    if not return_info:
        return state
    info = FitInfo(
        epochs=np.asarray(epoch),
        nodes=nodes,
        reached_capacity=nodes >= cfg.max_nodes,
        n_points=np.asarray(n_points),
        n_learned=np.asarray(len(cloud)),
    )
    return state, info


def fit_batch(
    points,
    valid=None,
    *,
    seeds=None,
    keys: jax.Array | None = None,
    config: GNGConfig | None = None,
    progress: Progress | None = None,
    return_info: bool = False,
    bucket: bool = True,
    mesh=None,
    init: GNGState | None = None,
) -> GNGState | tuple[GNGState, FitInfo]:
    """Learn one map per camera: ``fit`` of every camera, side by side.

    On CPU (no ``mesh``) every camera runs ``fit``'s programs at the batch's padded length, one
    camera per thread and one thread per core (``_fit_each_camera``): one set of programs for
    the batch. With a ``mesh``, or on an accelerator, one compiled call per unit serves all
    cameras (``fit``'s phases over a camera axis).

    Args:
      points: f32[C, D, F] clouds padded to a common length ``D``.
      valid: bool[C, D] which rows are points (default: all). Camera c's map is the map
        ``fit(points[c][valid[c]], key=keys[c])`` gives: bit for bit where XLA's arithmetic is
        the same for the batched program (it is on CPU), and it never depends on the other
        cameras: a camera that reaches ``max_nodes`` stops while the others go on.
      seeds: C integer seeds (default ``0..C-1``); or ``keys``, a batch of C keys.
      config: as for ``fit``.
      progress: as for ``fit``; ``nodes`` is then a list.
      return_info: also return a ``FitInfo`` with per-camera arrays.
      bucket: pad ``D`` with masked rows to ``jaxgng._compile.buckets.bucket_length(D)``, so that
      batches
        of other lengths in the same bucket reuse the compiled programs (as for ``fit``).
      mesh: a one-axis ``jax.sharding.Mesh`` (``jaxgng.gng.cameras.camera_mesh()``): the cameras are
        split over its devices, each device fitting its own block with no communication. When
        C is not a multiple of the device count, the batch is topped up with copies of camera
        0 whose maps are dropped. The maps are those of the unsharded call.
      init: continue from these maps (a batched ``GNGState`` with C maps, e.g. a previous
        ``fit_batch`` result), each as ``fit(..., init=select(init, c))`` does.

    Returns:
      A ``GNGState`` whose arrays have a leading camera axis (``jaxgng.select(state, c)``).
      A camera far from the origin is fitted about its own origin, as by ``fit``; the state's
      ``origin`` is then f32[C, 3], zeros for the cameras fitted where they are (None when
      no camera is far).
    """
    cfg = config if config is not None else GNGConfig()
    _check_config(cfg)
    mesh = check_mesh(mesh)
    points = np.asarray(points)
    if points.ndim != 3:
        raise ValueError(
            f"fit_batch takes points [C, D, F] (clouds padded to one length); got {points.shape}"
            "; use jaxgng.pad_clouds(list_of_clouds) to pad"
        )
    n_cams, n_rows, _ = points.shape
    if valid is None:
        valid = np.ones((n_cams, n_rows), bool)
    valid = np.asarray(valid)
    if valid.shape != (n_cams, n_rows) or valid.dtype != bool:
        raise ValueError(
            f"valid must be bool[{n_cams}, {n_rows}]; got {valid.dtype}{list(valid.shape)}"
        )
    clouds = [prepare_points(points[c][valid[c]], cfg, name=f"points[{c}]") for c in range(n_cams)]
    keys = _resolve_keys(seeds, keys, n_cams)
    n_points = np.array([len(c) for c in clouds])
    clouds = [sample_cloud(clouds[c], keys[c], cfg) for c in range(n_cams)]
    if any(len(c) < n for c, n in zip(clouds, n_points)):
        n_rows = max(len(c) for c in clouds)  # a sampled camera: pad to the longest sample
    if init is not None:
        init = check_init(init, cfg, clouds[0].shape[1], n_cams=n_cams)
    inits = [None if init is None else select(init, c) for c in range(n_cams)]
    origins = []
    for c in range(n_cams):
        clouds[c], origin, inits[c] = _centre(clouds[c], inits[c], f"points[{c}]")
        origins.append(origin)
    length = bucket_length(n_rows) if bucket else n_rows
    padded, masks = pad_clouds(clouds, length=length)
    if mesh is None and jax.default_backend() == "cpu":
        state, epochs = _fit_each_camera(padded, masks, keys, cfg, inits, clouds, progress)
    else:
        state, epochs = _fit_cameras_at_once(
            padded, masks, keys, cfg, mesh, init is not None, inits, clouds, progress
        )
    nodes = _node_counts(state)
    _warn_short(nodes, cfg)
    if any(origin is not None for origin in origins):
        stacked = np.stack([np.zeros(3) if o is None else o for o in origins])
        state = dataclasses.replace(state, origin=jnp.asarray(stacked, jnp.float32))
    if not return_info:
        return state
    info = FitInfo(
        epochs=epochs,
        nodes=nodes,
        reached_capacity=nodes >= cfg.max_nodes,
        n_points=n_points,
        n_learned=np.array([len(c) for c in clouds]),
    )
    return state, info


def _fit_cameras_at_once(padded, masks, keys, cfg, mesh, continued, inits, clouds, progress):
    """``fit_batch``'s cameras in the batched programs, over a mesh or on an accelerator.

    Returns ``(state with a leading camera axis, i32[C] epochs)``.
    """
    n_cams = len(padded)
    n_total = n_cams
    if mesh is not None and n_cams % mesh.size:
        # Top up to a multiple of the device count with copies of camera 0 (dropped below).
        n_total = -(-n_cams // mesh.size) * mesh.size
        extra = np.zeros(n_total - n_cams, np.int32)
        padded = np.concatenate([padded, padded[extra]])
        masks = np.concatenate([masks, masks[extra]])
        keys = jnp.concatenate([keys, keys[extra]])

    place = (
        jnp.asarray
        if mesh is None
        else functools.partial(jax.device_put, device=camera_sharding(mesh))
    )
    points_j, valid_j, keys = place(padded), place(masks), place(keys)
    if not continued:
        points_j, valid_j, state, regions, per_region = _start_batch(
            points_j, valid_j, keys, cfg=cfg, mesh=mesh
        )
    else:  # the old maps, learning by Hilbert-order regions
        points_j, valid_j, regions, per_region = _in_curve_order(
            points_j, valid_j, cfg.n_starts, _BATCH, mesh=mesh
        )
        _prefetch_learning(_BATCH, points_j, cfg, mesh=mesh)
        # (on the host while XLA sorts the clouds; a top-up copy of camera 0 takes its map)
        refreshed = [refresh(inits[c], clouds[c])[0] for c in range(n_cams)]
        refreshed += [refreshed[0]] * (n_total - n_cams)
        state = jax.tree_util.tree_map(lambda *maps: jnp.stack(maps), *refreshed)
        state = state if mesh is None else jax.device_put(state, camera_sharding(mesh))
    phases = range(1, cfg.n_phases + 1) if not continued else continued_phases(cfg)
    _report(progress, state, epoch=0, phase=0, stage="initialised", n_cams=n_cams)
    done = np.zeros(n_total, bool)
    epochs = np.zeros(n_total, np.int32)
    for epoch in range(1, cfg.max_epochs + 1):
        number = epoch if not continued else continued_epoch(epoch, cfg)
        rows, prune = _epoch_inputs(regions, per_region, keys, number, cfg, _BATCH, mesh=mesh)
        epochs[~done] = epoch
        inputs = (points_j, rows, per_region, prune, number, place(done))
        for phase in phases:  # one program for every phase
            state = _phase_batch(state, *inputs, phase, cfg=cfg, mesh=mesh)
            _report(progress, state, epoch=epoch, phase=phase, stage="phase", n_cams=n_cams)
        done = done | (_node_counts(state) >= cfg.max_nodes)
        if done.all():
            break
    if n_total != n_cams:
        state = jax.tree_util.tree_map(lambda a: a[:n_cams], state)
        epochs = epochs[:n_cams]
    return state, epochs


def _fit_each_camera(padded, masks, keys, cfg, inits, clouds, progress):
    """``fit_batch``'s cameras on CPU: each camera's ``fit`` (``_fit_cloud``), side by side.

    Every camera runs the single-cloud programs of ``fit`` at the batch's padded length (one
    set of programs for the batch, shared with ``fit`` of a cloud in that bucket), so its map
    is ``fit``'s bit for bit, and it stops as soon as its own map is full. The cameras run on
    one thread per core: XLA:CPU runs programs called from different threads at the same
    time, while one thread's programs run one after another (and a batched ``lax.map`` runs
    the cameras one after another inside a program). Progress events are those of the
    batched programs: event k once every camera has reached it (or finished), from the
    calling thread.

    Returns ``(state with a leading camera axis, i32[C] epochs)``.
    """
    n_cams = len(padded)
    # Ask for the programs once, from this thread, before the cameras race to them.
    points0, valid0, key0 = jnp.asarray(padded[0]), jnp.asarray(masks[0]), keys[0]
    _prefetch_start(_SINGLE, points0, valid0, key0, cfg, fresh=all(i is None for i in inits))
    _prefetch_learning(_SINGLE, points0, cfg)
    events = None if progress is None else _CameraEvents(progress, n_cams)

    def one(c):
        try:
            report = None if events is None else functools.partial(events.add, c)
            return _fit_cloud(padded[c], masks[c], keys[c], cfg, inits[c], clouds[c], report)
        finally:
            if events is not None:
                events.finish(c)

    workers = min(n_cams, _cores())
    if workers == 1:
        results = [one(c) for c in range(n_cams)]
        if events is not None:
            events.drain()
    else:
        pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxgng-camera")
        try:
            # the largest clouds first, so that the last camera to start is a small one
            order = np.argsort(-masks.sum(axis=1), kind="stable")
            futures = {int(c): pool.submit(one, int(c)) for c in order}
            if events is not None:
                events.drain()
            results = [futures[c].result() for c in range(n_cams)]
        finally:  # on an error or Ctrl-C no camera that has not started starts
            pool.shutdown(wait=True, cancel_futures=True)
    states, epochs = zip(*results)
    # stacked on the host: no program to compile for it
    state = jax.tree_util.tree_map(lambda *maps: jnp.asarray(np.stack(maps)), *states)
    return state, np.asarray(epochs, np.int32)


class _CameraEvents:
    """Per-camera progress reports of ``_fit_each_camera``, passed on as batch events."""

    def __init__(self, progress: Progress, n_cams: int):
        self.progress = progress
        self.events: list[list[dict]] = [[] for _ in range(n_cams)]
        self.finished = [False] * n_cams
        self.sent = 0
        self.changed = threading.Condition()

    def add(self, camera: int, state: GNGState, **event) -> None:
        event["nodes"] = int(_node_counts(state))
        with self.changed:
            self.events[camera].append(event)
            self.changed.notify()

    def finish(self, camera: int) -> None:
        with self.changed:
            self.finished[camera] = True
            self.changed.notify()

    def drain(self) -> None:
        """Send event after event as every camera reaches it, until every camera finished."""
        while True:
            with self.changed:
                while True:
                    k = self.sent
                    ready = all(len(e) > k or f for e, f in zip(self.events, self.finished))
                    if ready:
                        break
                    self.changed.wait()
                if not any(len(e) > k for e in self.events):
                    return  # every camera finished before event k
                first = next(e[k] for e in self.events if len(e) > k)
                # a camera that stopped earlier keeps its last count, as in the batched loop
                nodes = [(e[k] if len(e) > k else e[-1])["nodes"] for e in self.events]
                self.sent += 1
            self.progress({**{n: v for n, v in first.items() if n != "nodes"}, "nodes": nodes})


def _on_a_thread(fn, *args) -> Callable[[], object]:
    """Start ``fn(*args)`` on a thread of its own; the returned call waits for its result (or
    raises its error). A thread per call, not a pool: nothing is left behind for a forked
    process to wait on."""
    out = {}

    def run():
        try:
            out["value"] = fn(*args)
        except BaseException as error:  # handed to the caller, who decides
            out["error"] = error

    thread = threading.Thread(target=run, name="jaxgng-refresh", daemon=True)
    thread.start()

    def result():
        thread.join()
        if "error" in out:
            raise out["error"]
        return out["value"]

    return result


def _cores() -> int:
    """CPU cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


# fold_in data of the sample's key: a key of its own, so that no other draw of a fit changes
_SAMPLE_SALT = 0x5A3D1E


def sample_cloud(cloud: np.ndarray, key: jax.Array, cfg: GNGConfig) -> np.ndarray:
    """The points a fit learns from: ``cloud``, or ``cfg.max_points`` of its rows at random.

    A cloud of at most ``GNGConfig.max_points`` valid points comes back as it is (the same
    array), so its fit is the paper's. A larger one gives a uniform random sample of
    ``max_points`` rows without replacement, in input order, drawn with numpy from a key
    folded out of the fit's ``key`` (the initialisation and the epochs draw from ``key``
    as before): ``fit(cloud, key=k)`` is then ``fit(sample_cloud(cloud, k, cfg), key=k)``
    with ``max_points=None``. This is a departure from the paper for large clouds
    (docs/algorithm.md, "Large clouds").

    Args:
      cloud: f[D, F], checked (``prepare_points``).
      key: the fit's ``jax.random`` key (one camera's).
      cfg: the config; ``max_points=None`` never samples.
    """
    limit = cfg.max_points
    if limit is None or len(cloud) <= limit:
        return cloud
    words = np.asarray(jax.random.key_data(jax.random.fold_in(key, _SAMPLE_SALT)))
    rng = np.random.default_rng([int(w) for w in words.ravel()])
    rows = np.sort(rng.choice(len(cloud), size=limit, replace=False, shuffle=False))
    return cloud[rows]


def pad_clouds(clouds, length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stack clouds of different sizes into f32[C, D, F] with a bool[C, D] valid mask.

    Args:
      clouds: a list of f32[D_i, F] arrays (or ``open3d.geometry.PointCloud``s) with one
        common F.
      length: D, at least the largest D_i (default: the largest D_i).

    Returns:
      f32[C, D, F] (f64[C, D, F] when a float64 cloud lies far from the origin, so that
      ``fit_batch`` can centre it without loss: ``jaxgng._util.origin``) and bool[C, D].
    """
    clouds = [np.asarray(as_points(c)) for c in clouds]
    wide = any(_keeps_float64(c) for c in clouds)
    clouds = [np.asarray(c, np.float64 if wide else np.float32) for c in clouds]
    if not clouds:
        raise ValueError("pad_clouds needs at least one cloud")
    widths = {c.shape[1] if c.ndim == 2 else None for c in clouds}
    if len(widths) != 1 or None in widths:
        raise ValueError(
            f"clouds must all be [D_i, F] with one F; got shapes {[c.shape for c in clouds]}"
        )
    longest = max(len(c) for c in clouds)
    length = longest if length is None else length
    if length < longest:
        raise ValueError(f"length {length} is shorter than the longest cloud ({longest})")
    padded = np.zeros((len(clouds), length, widths.pop()), np.float64 if wide else np.float32)
    valid = np.zeros((len(clouds), length), bool)
    for c, cloud in enumerate(clouds):
        padded[c, : len(cloud)] = cloud
        valid[c, : len(cloud)] = True
    return padded, valid


def prepare_points(points, cfg: GNGConfig | None = None, name: str = "points") -> np.ndarray:
    """Check a cloud and return it as C-contiguous float32 (the checks ``fit`` makes).

    ``jaxgng._util.checks.check_points`` with the config's minimum size, ``n_starts *
    2^n_phases`` points, so that every phase sees every region. A float64 cloud whose mean lies
    256 m or more from the origin comes back as float64 (``jaxgng._util.origin``).

    Raises:
      TypeError: non-float data.
      ValueError: wrong rank or width, colours outside [0, 1], too few points.
    """
    cfg = cfg if cfg is not None else GNGConfig()
    return check_points(
        points,
        name,
        min_points=cfg.min_points,
        too_few=f"Fast MS-DBL-GNG needs at least n_starts * 2^n_phases = {cfg.min_points} for "
        "every phase to see every region: give more points or a config with smaller n_starts / "
        "n_phases",
    )


def _keeps_float64(cloud: np.ndarray) -> bool:
    """Whether a float64 cloud f[D, >=3] lies far from the origin (``jaxgng._util.origin``)."""
    return (
        cloud.ndim == 2
        and cloud.shape[1] >= 3
        and np.issubdtype(cloud.dtype, np.floating)
        and cloud.dtype.itemsize > 4
        and is_far(cloud[:, :3])
    )


def _centre(cloud: np.ndarray, init: GNGState | None, name: str):
    """A checked cloud about its origin, as float32, with that origin and ``init`` moved to it.

    Returns ``(f32[D, F], origin f64[3] or None, init or None)``: the origin is
    ``origin.choose_origin`` of the cloud, keeping ``init``'s while the cloud is near it; the
    returned ``init`` has its weights about the new origin and no ``origin`` leaf, as the
    jitted programs take it. Far float32 coordinates, which the caller has already rounded
    to a millimetre or coarser, are fitted as they are, with a warning.
    """
    old = None if init is None else state_origin(init)
    origin = choose_origin(cloud[:, :3], old)
    if origin is not None and cloud.dtype == np.float32:
        spacing = float(np.spacing(np.float32(np.max(np.abs(origin)))))
        if spacing >= 1e-3:
            warnings.warn(
                f"{name}: float32 coordinates {np.max(np.abs(origin)):.3g} m from the origin "
                f"hold only steps of {spacing:.2g} m: give them as float64 (read_cloud keeps a "
                "PLY's doubles) to fit them at full precision",
                stacklevel=3,
            )
    if init is not None:
        same = (old is None and origin is None) or (
            old is not None and origin is not None and np.array_equal(old, origin)
        )
        weights = init.weights
        if not same:
            weights = jnp.asarray(rebase(init.weights, init.active, old, origin))
        init = dataclasses.replace(init, weights=weights, origin=None)
    return shift(cloud, origin), origin, init


def _warn_short(nodes: np.ndarray, cfg: GNGConfig) -> None:
    """Warn when a map (or some camera's) stopped short of ``max_nodes``."""
    short = np.flatnonzero(np.atleast_1d(nodes) < cfg.max_nodes)
    if len(short):
        which = "the map has" if np.ndim(nodes) == 0 else f"cameras {short.tolist()} have"
        counts = np.atleast_1d(nodes)[short].tolist()
        warnings.warn(
            f"{which} {counts} of max_nodes={cfg.max_nodes} nodes after max_epochs="
            f"{cfg.max_epochs} epochs (FitInfo.reached_capacity is False): give more points, "
            "fewer max_nodes, or more max_epochs",
            stacklevel=3,
        )


def _check_config(cfg):
    if not isinstance(cfg, GNGConfig):
        raise TypeError(f"config must be a jaxgng.GNGConfig; got {type(cfg).__name__}")


def _resolve_key(seed, key):
    if seed is not None and key is not None:
        raise ValueError("give seed or key, not both")
    if key is not None:
        return _check_key(key)
    seed = 0 if seed is None else seed
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise TypeError(f"seed must be an int; got {type(seed).__name__}")
    if not 0 <= int(seed) < 2**32:
        # jax.random.key keeps 32 bits: 2**32 + 5 would silently be seed 5.
        raise ValueError(f"seed must lie in [0, 2**32); got {seed}")
    return jax.random.key(int(seed))


def _resolve_keys(seeds, keys, n):
    if seeds is not None and keys is not None:
        raise ValueError("give seeds or keys, not both")
    if keys is not None:
        keys = _check_key(keys)
        if keys.shape != (n,):
            raise ValueError(f"keys must be a batch of {n} keys; got shape {keys.shape}")
        return keys
    seeds = list(range(n)) if seeds is None else list(seeds)
    if len(seeds) != n:
        raise ValueError(f"seeds must hold one int per camera ({n}); got {len(seeds)}")
    return jnp.stack([_resolve_key(s, None) for s in seeds])


def _check_key(key):
    key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key
    if key.dtype == jnp.uint32 and key.shape[-1:] == (2,):
        return jax.random.wrap_key_data(key)
    raise TypeError("key must be a jax.random.key (or legacy PRNGKey) array")


def _node_counts(state: GNGState) -> np.ndarray:
    """i32[] or i32[C]: active nodes, counted on the host (a device sum would be one more
    program for a new process to compile)."""
    return np.asarray(np.count_nonzero(np.asarray(state.active), axis=-1), np.int32)


def _report(progress, state: GNGState, n_cams: int | None = None, **event):
    if progress is not None:
        nodes = _node_counts(state)
        event["nodes"] = (nodes if n_cams is None else nodes[:n_cams]).tolist()
        progress(event)
