"""Fast MS-DBL-GNG end to end: checks at the API edge, jitted phases, epochs, several cameras."""

from __future__ import annotations

import dataclasses
import functools
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxgng.batches import phase_batch, shuffle_regions
from jaxgng.config import GNGConfig
from jaxgng.initialise import initialise
from jaxgng.learning import grow, learn, update
from jaxgng.state import GNGState

Progress = Callable[[dict], None]


@dataclasses.dataclass(frozen=True)
class FitInfo:
    """What a fit did, for logs and benchmarks (not needed to use the map).

    Attributes:
      epochs: i32[] or i32[C]: epochs run (passes over the L phases).
      nodes: i32[] or i32[C]: final node count.
      reached_capacity: bool[] or bool[C]: whether the final count reached ``max_nodes``.
      n_points: valid points per cloud, after dropping non-finite rows.
    """

    epochs: np.ndarray
    nodes: np.ndarray
    reached_capacity: np.ndarray
    n_points: np.ndarray


# --- one cloud, pure and unbatched: the units that fit vmaps and jits ------------------------


def _start(points, valid, key, cfg: GNGConfig):
    init_key, _ = jax.random.split(key)
    return initialise(points, valid, init_key, cfg)


def _epoch_keys(key, epoch):
    """Keys of one epoch: the region shuffle, then one per update."""
    epoch_key = jax.random.fold_in(jax.random.split(key)[1], epoch)
    return jax.random.split(epoch_key, 2)


def _shuffle(labels, key, epoch):
    shuffle_key, _ = _epoch_keys(key, epoch)
    return shuffle_regions(labels, shuffle_key)


def _phase(state, points, order, per_region, key, epoch, phase: int, cfg: GNGConfig):
    """One learning phase: its mini-batch learned ``learnings_per_phase`` times (Alg. 2)."""
    batch, valid = phase_batch(points, order, per_region, phase, cfg)
    _, update_key = _epoch_keys(key, epoch)
    for repeat in range(cfg.learnings_per_phase):
        step_key = jax.random.fold_in(update_key, phase * cfg.learnings_per_phase + repeat)
        acc = learn(state, batch, valid, cfg)
        state = update(state, acc, step_key, cfg)
        state = grow(state, cfg)
    return state


_start_jit = jax.jit(_start, static_argnames="cfg")
_shuffle_jit = jax.jit(_shuffle)
_phase_jit = jax.jit(_phase, static_argnames=("phase", "cfg"))


@functools.partial(jax.jit, static_argnames="cfg")
def _start_batch(points, valid, keys, cfg):
    return jax.vmap(functools.partial(_start, cfg=cfg))(points, valid, keys)


@jax.jit
def _shuffle_batch(labels, keys, epoch):
    return jax.vmap(_shuffle, in_axes=(0, 0, None))(labels, keys, epoch)


@functools.partial(jax.jit, static_argnames=("phase", "cfg"))
def _phase_batch(state, points, order, per_region, keys, epoch, done, phase, cfg):
    step = functools.partial(_phase, phase=phase, cfg=cfg)
    new = jax.vmap(step, in_axes=(0, 0, 0, 0, 0, None))(
        state, points, order, per_region, keys, epoch
    )
    # A camera that has finished keeps its map, so it never depends on its batch-mates.
    keep = lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)
    return jax.tree_util.tree_map(keep, state, new)


# --- the public entry points ------------------------------------------------------------------


def fit(
    points,
    *,
    seed: int | None = None,
    key: jax.Array | None = None,
    config: GNGConfig | None = None,
    progress: Progress | None = None,
    return_info: bool = False,
) -> GNGState | tuple[GNGState, FitInfo]:
    """Learn a Fast MS-DBL-GNG topological map of one point cloud.

    Args:
      points: f32[D, 3] xyz or f32[D, 6] xyz + rgb in [0, 1] (numpy or jax, any float dtype;
        computed in float32). Rows holding NaN or Inf are dropped with a warning.
      seed: integer seed (default 0); or give ``key`` instead.
      key: a ``jax.random`` key.
      config: ``GNGConfig()`` by default (the paper's parameters).
      progress: called after the initialisation and after each phase with a dict
        (``epoch``, ``phase``, ``nodes``, ``stage``), e.g. to drive a progress bar.
      return_info: also return a ``FitInfo``.

    Returns:
      The network (unbatched ``GNGState``); with ``return_info``, ``(state, info)``.

    Every phase is one jitted program, compiled once per (cloud size, feature count, config):
    a second fit of a cloud of the same size compiles nothing.
    """
    cfg = config if config is not None else GNGConfig()
    _check_config(cfg)
    cloud = prepare_points(points, cfg)
    key = _resolve_key(seed, key)
    points_j = jnp.asarray(cloud)
    valid = jnp.ones((len(cloud),), bool)

    state, labels, per_region = _start_jit(points_j, valid, key, cfg=cfg)
    _report(progress, epoch=0, phase=0, stage="initialised", nodes=state.n_active())
    epoch = 0
    for epoch in range(1, cfg.max_epochs + 1):
        order = _shuffle_jit(labels, key, epoch)
        for phase in range(1, cfg.n_phases + 1):
            state = _phase_jit(state, points_j, order, per_region, key, epoch, phase=phase, cfg=cfg)
            _report(progress, epoch=epoch, phase=phase, stage="phase", nodes=state.n_active())
        if int(state.n_active()) >= cfg.max_nodes:
            break
    if not return_info:
        return state
    nodes = np.asarray(state.n_active())
    info = FitInfo(
        epochs=np.asarray(epoch),
        nodes=nodes,
        reached_capacity=nodes >= cfg.max_nodes,
        n_points=np.asarray(len(cloud)),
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
) -> GNGState | tuple[GNGState, FitInfo]:
    """Learn one map per camera in single compiled calls (``jax.vmap`` of ``fit``'s phases).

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

    Returns:
      A ``GNGState`` whose arrays have a leading camera axis (``jaxgng.select(state, c)``).
    """
    cfg = config if config is not None else GNGConfig()
    _check_config(cfg)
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
    clouds, masks = [], []
    for c in range(n_cams):
        cloud = prepare_points(points[c][valid[c]], cfg, name=f"points[{c}]")
        clouds.append(cloud)
    padded, masks = pad_clouds(clouds, length=n_rows)
    keys = _resolve_keys(seeds, keys, n_cams)

    points_j, valid_j = jnp.asarray(padded), jnp.asarray(masks)
    state, labels, per_region = _start_batch(points_j, valid_j, keys, cfg=cfg)
    _report(progress, epoch=0, phase=0, stage="initialised", nodes=state.n_active())
    done = np.zeros(n_cams, bool)
    epochs = np.zeros(n_cams, np.int32)
    for epoch in range(1, cfg.max_epochs + 1):
        order = _shuffle_batch(labels, keys, epoch)
        epochs[~done] = epoch
        for phase in range(1, cfg.n_phases + 1):
            state = _phase_batch(
                state,
                points_j,
                order,
                per_region,
                keys,
                epoch,
                jnp.asarray(done),
                phase=phase,
                cfg=cfg,
            )
            _report(progress, epoch=epoch, phase=phase, stage="phase", nodes=state.n_active())
        done = done | (np.asarray(state.n_active()) >= cfg.max_nodes)
        if done.all():
            break
    if not return_info:
        return state
    nodes = np.asarray(state.n_active())
    info = FitInfo(
        epochs=epochs,
        nodes=nodes,
        reached_capacity=nodes >= cfg.max_nodes,
        n_points=np.array([len(c) for c in clouds]),
    )
    return state, info


def pad_clouds(clouds, length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stack clouds of different sizes into f32[C, D, F] with a bool[C, D] valid mask.

    Args:
      clouds: a list of f32[D_i, F] arrays with one common F.
      length: D, at least the largest D_i (default: the largest D_i).
    """
    clouds = [np.asarray(c, np.float32) for c in clouds]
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
    padded = np.zeros((len(clouds), length, widths.pop()), np.float32)
    valid = np.zeros((len(clouds), length), bool)
    for c, cloud in enumerate(clouds):
        padded[c, : len(cloud)] = cloud
        valid[c, : len(cloud)] = True
    return padded, valid


def prepare_points(points, cfg: GNGConfig | None = None, name: str = "points") -> np.ndarray:
    """Check a cloud and return it as C-contiguous float32 (the checks ``fit`` makes).

    Raises:
      TypeError: non-float data.
      ValueError: wrong rank or width, colours outside [0, 1], too few points.
    """
    cfg = cfg if cfg is not None else GNGConfig()
    if isinstance(points, (list, tuple)):
        points = np.asarray(points)
    if not hasattr(points, "shape") or not hasattr(points, "dtype"):
        raise TypeError(f"{name} must be a numpy or jax array; got {type(points).__name__}")
    if points.ndim != 2 or points.shape[1] not in (3, 6):
        raise ValueError(
            f"{name} must be [D, 3] (xyz) or [D, 6] (xyz + rgb); got shape {tuple(points.shape)}"
        )
    if not np.issubdtype(np.dtype(points.dtype), np.floating):
        raise TypeError(
            f"{name} must hold floats (xyz in metres, rgb in [0, 1]); got "
            f"{points.dtype}: convert with points.astype(np.float32) (and rgb / 255)"
        )
    cloud = np.asarray(points, dtype=np.float32)
    finite = np.isfinite(cloud).all(axis=1)
    if not finite.all():
        dropped = int((~finite).sum())
        warnings.warn(f"{name}: dropped {dropped} rows holding NaN or Inf", stacklevel=3)
        cloud = cloud[finite]
    if cloud.shape[1] == 6 and len(cloud):
        low, high = float(cloud[:, 3:].min()), float(cloud[:, 3:].max())
        if low < 0.0 or high > 1.0:
            hint = " (looks like 0-255: divide by 255)" if high > 1.0 else ""
            raise ValueError(f"{name}: colours must lie in [0, 1]; got [{low:g}, {high:g}]{hint}")
    if len(cloud) < cfg.min_points:
        raise ValueError(
            f"{name}: {len(cloud)} points; Fast MS-DBL-GNG needs at least n_starts * 2^n_phases "
            f"= {cfg.min_points} for every phase to see every region: give more points or a "
            "config with smaller n_starts / n_phases"
        )
    return np.ascontiguousarray(cloud)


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


def _report(progress, **event):
    if progress is not None:
        nodes = np.asarray(event["nodes"])
        event["nodes"] = nodes.tolist()
        progress(event)
