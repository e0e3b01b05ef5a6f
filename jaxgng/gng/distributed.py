"""Several processes (hosts): ``initialize_distributed`` wraps ``jax.distributed.initialize``;
``fit_batch_distributed`` then gives every process a contiguous block of the cameras, fits it on
that process's devices and gathers all the maps onto every process (docs/scale.md).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from jaxgng.gng.cameras import camera_mesh
from jaxgng.gng.fitting import FitInfo, _resolve_keys, fit_batch
from jaxgng.gng.state import GNGState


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
