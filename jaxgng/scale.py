"""Scale: size buckets, the camera axis sharded over devices, and several hosts.

Three tools let one compiled program serve many cameras (docs/scale.md):

* **Size buckets.** ``fit`` and ``fit_batch`` pad every cloud with masked rows up to
  ``bucket_length(D)``, the next length of the form ``2^k * {1, 1.25, 1.5, 1.75}``, so clouds of
  different sizes in one bucket share their compiled programs. Padding costs at most 25 % more
  rows (12 % on average) and never changes a map: padded rows carry ``valid=False``, the
  regions take ``B = n_valid // n_starts`` valid points each, and the random tickets do not
  depend on the padded length.
* **Devices.** ``fit_batch(..., mesh=camera_mesh())`` splits the camera axis over the devices of
  a one-axis ``jax.sharding.Mesh``; every device runs the same vmapped phases on its own
  cameras inside ``jax.shard_map``, with no communication between devices.
* **Hosts.** ``initialize_distributed`` wraps ``jax.distributed.initialize``;
  ``fit_batch_distributed`` then gives every process a contiguous block of the cameras, fits it
  on that process's devices and gathers all the maps onto every process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

CAMERA_AXIS = "cameras"
# Bucket lengths are 2^k times these quarters: 4 steps per octave, at most 25 % padding.
BUCKET_QUARTERS = (4, 5, 6, 7)
_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
_CACHE_READ_EVENT = "/jax/compilation_cache/cache_retrieval_time_sec"  # a persistent-cache hit


def bucket_length(n_points: int) -> int:
    """The padded length of a cloud of ``n_points`` rows: the smallest ``2^k * q / 4 >= n_points``.

    ``q`` is one of 4, 5, 6, 7 (so lengths run 4, 5, 6, 7, 8, 10, 12, 14, 16, 20, ...,
    262144, 327680, 393216, 458752, 524288, ...). Clouds whose lengths round up to the same
    bucket share their compiled programs.

    Raises:
      TypeError: ``n_points`` is not an int.
      ValueError: ``n_points < 1``.
    """
    if not isinstance(n_points, (int, np.integer)) or isinstance(n_points, bool):
        raise TypeError(f"n_points must be an int; got {type(n_points).__name__}")
    n_points = int(n_points)
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1; got {n_points}")
    octave = 1
    while True:
        for quarter in BUCKET_QUARTERS:
            if quarter * octave >= n_points:
                return quarter * octave
        octave *= 2


@dataclasses.dataclass
class CompileCount:
    """The XLA programs a process built inside ``count_compilations``.

    ``count`` is every program the process did not already hold in memory: compiled or read
    from the persistent compilation cache (``loaded`` of them); ``seconds`` is XLA's time for
    them all. Counting both makes "compiles nothing" mean the same with the cache on or off.
    """

    count: int = 0
    loaded: int = 0
    seconds: float = 0.0


@contextlib.contextmanager
def count_compilations():
    """Count the programs built in a ``with`` block (a ``jax.monitoring`` listener).

    Yields:
      A ``CompileCount`` whose fields grow as programs are compiled or read from the
      persistent cache; programs found in JAX's in-memory cache are not counted.
    """
    counter = CompileCount()

    def listen(event, duration, **_):
        # JAX reports a backend compile for a program read from the persistent cache too (with
        # a cache-read event beside it): one program each, the reads counted apart.
        if event == _COMPILE_EVENT:
            counter.count += 1
            counter.seconds += float(duration)
        elif event == _CACHE_READ_EVENT:
            counter.loaded += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield counter
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def camera_mesh(devices=None) -> Mesh:
    """A one-axis ``Mesh`` (axis ``"cameras"``) over ``devices`` (default: this process's devices).

    Pass it as ``fit_batch(..., mesh=...)`` to split the cameras over the devices.
    """
    devices = list(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ValueError("camera_mesh needs at least one device")
    return Mesh(np.array(devices), (CAMERA_AXIS,))


def check_mesh(mesh) -> Mesh | None:
    """``mesh`` if it is a one-axis ``Mesh`` (or None); a clear error otherwise."""
    if mesh is None:
        return None
    if not isinstance(mesh, Mesh):
        raise TypeError(
            f"mesh must be a jax.sharding.Mesh (e.g. jaxgng.scale.camera_mesh()); got "
            f"{type(mesh).__name__}"
        )
    if len(mesh.axis_names) != 1:
        raise ValueError(
            f"mesh must have one axis (the camera axis); got axes {mesh.axis_names}: "
            "use jaxgng.scale.camera_mesh(devices)"
        )
    return mesh


def over_cameras(fn, mesh: Mesh | None, batched: tuple[bool, ...]):
    """``fn`` run per device on its block of cameras (``jax.shard_map``); ``fn`` when no mesh.

    Args:
      fn: a function of camera-batched arrays (already vmapped), returning a pytree of
        camera-batched arrays.
      mesh: a one-axis mesh, or None.
      batched: per positional argument, whether it has the camera axis (False: replicated).
    """
    if mesh is None:
        return fn
    axis = mesh.axis_names[0]
    specs = tuple(P(axis) if b else P() for b in batched)
    # Each device computes its cameras alone; there is nothing to check across devices.
    return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(axis), check_vma=False)


def camera_sharding(mesh: Mesh) -> NamedSharding:
    """The sharding of an array whose leading axis is the camera axis."""
    return NamedSharding(mesh, P(mesh.axis_names[0]))


# --- several hosts ----------------------------------------------------------------------------


def initialize_distributed(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    local_device_ids=None,
    timeout_s: int = 120,
) -> tuple[int, int]:
    """Join a multi-process JAX job (``jax.distributed.initialize``); call before any JAX work.

    Args:
      coordinator_address: ``"host:port"`` of process 0, the same for every process. With all
        three left None, JAX reads them from the cluster environment (SLURM, Open MPI, ...).
      num_processes: how many processes take part.
      process_id: this process's rank, ``0 <= process_id < num_processes``.
      local_device_ids: which local devices this process uses (default: all).
      timeout_s: how long to wait for the other processes to join.

    Returns:
      ``(jax.process_index(), jax.process_count())``.
    """
    given = [coordinator_address is not None, num_processes is not None, process_id is not None]
    if any(given) and not all(given):
        raise ValueError(
            "give coordinator_address, num_processes and process_id together (or none of them, "
            "to read them from the cluster environment)"
        )
    if num_processes is not None:
        if not isinstance(num_processes, int) or num_processes < 1:
            raise ValueError(f"num_processes must be a positive int; got {num_processes!r}")
        if not isinstance(process_id, int) or not 0 <= process_id < num_processes:
            raise ValueError(f"process_id must be in 0..{num_processes - 1}; got {process_id!r}")
    jax.distributed.initialize(
        coordinator_address=coordinator_address,
        num_processes=num_processes,
        process_id=process_id,
        local_device_ids=local_device_ids,
        initialization_timeout=timeout_s,
    )
    return jax.process_index(), jax.process_count()


def process_cameras(
    n_cameras: int, process_index: int | None = None, process_count: int | None = None
) -> range:
    """The cameras one process fits: a contiguous block of ``ceil(C / process_count)``."""
    index = jax.process_index() if process_index is None else process_index
    count = jax.process_count() if process_count is None else process_count
    share = math.ceil(n_cameras / count)
    return range(min(n_cameras, index * share), min(n_cameras, (index + 1) * share))


def fit_batch_distributed(
    points,
    valid=None,
    *,
    seeds=None,
    keys=None,
    config=None,
    bucket: bool = True,
    return_info: bool = False,
):
    """``fit_batch`` with the cameras split across the processes of a ``jax.distributed`` job.

    Every process calls it with the same arguments (the whole batch). Process p fits the
    cameras ``process_cameras(C)`` on its own devices (sharded over them when it has several),
    then the maps are gathered (``multihost_utils.process_allgather``), so every process
    returns the whole batch: camera c's map is the one ``fit_batch`` on one process gives.

    Args:
      points, valid, seeds, keys, config, bucket, return_info: as for ``jaxgng.fit_batch``.

    Returns:
      A camera-batched ``GNGState`` (on this process's default device); with ``return_info``,
      ``(state, info)``.
    """
    from jax.experimental import multihost_utils

    from jaxgng.fitting import FitInfo, _resolve_keys, fit_batch
    from jaxgng.state import GNGState

    points = np.asarray(points)
    if points.ndim != 3:
        raise ValueError(
            f"fit_batch_distributed takes points [C, D, F]; got {points.shape}; use "
            "jaxgng.pad_clouds(list_of_clouds) to pad"
        )
    n_cams = points.shape[0]
    valid = np.ones(points.shape[:2], bool) if valid is None else np.asarray(valid)
    if valid.shape != points.shape[:2]:
        raise ValueError(f"valid must be bool{list(points.shape[:2])}; got {list(valid.shape)}")
    all_keys = _resolve_keys(seeds, keys, n_cams)
    count = jax.process_count()
    mine = list(process_cameras(n_cams))
    share = math.ceil(n_cams / count)
    # Every process gathers the same number of maps: a short block repeats a camera.
    chosen = (mine or [0]) + [mine[-1] if mine else 0] * (share - max(len(mine), 1))
    chosen = np.array(chosen[:share])
    local = jax.local_devices()
    mesh = camera_mesh(local) if len(local) > 1 else None
    state, info = fit_batch(
        points[chosen],
        valid[chosen],
        keys=all_keys[chosen],
        config=config,
        bucket=bucket,
        mesh=mesh,
        return_info=True,
    )
    block = {
        "weights": np.asarray(state.weights),
        "error": np.asarray(state.error),
        "active": np.asarray(state.active),
        "edges": np.asarray(state.edges),
        "fresh": np.asarray(state.fresh),
        "epochs": np.asarray(info.epochs),
        "nodes": np.asarray(info.nodes),
        "n_points": np.asarray(info.n_points),
        # zeros for cameras fitted where they are (GNGState.origin)
        "origin": np.zeros((len(chosen), 3), np.float32)
        if state.origin is None
        else np.asarray(state.origin),
    }
    if count > 1:
        block = multihost_utils.process_allgather(block, tiled=False)
    # [P, share, ...] blocks in process order are the cameras in order.
    whole = _join_blocks(block, count, n_cams)
    fields = ("weights", "error", "active", "edges", "fresh")
    state = GNGState(**{name: jax.numpy.asarray(whole[name]) for name in fields})
    if np.any(whole["origin"]):  # as fit_batch: an origin only where some camera is far
        state = dataclasses.replace(state, origin=jax.numpy.asarray(whole["origin"]))
    if not return_info:
        return state
    nodes = whole["nodes"]
    info = FitInfo(
        epochs=whole["epochs"],
        nodes=nodes,
        reached_capacity=nodes >= state.capacity,
        n_points=whole["n_points"],
    )
    return state, info


def _join_blocks(block: dict, count: int, n_cams: int) -> dict:
    joined = {}
    for name, array in block.items():
        array = np.asarray(array)
        if count > 1:  # [P, share, ...] -> [P * share, ...]
            array = array.reshape((-1,) + array.shape[2:])
        joined[name] = array[:n_cams]
    return joined
