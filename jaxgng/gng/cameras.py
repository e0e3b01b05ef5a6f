"""The camera axis over devices: ``fit_batch(..., mesh=camera_mesh())`` splits the cameras over
the devices of a one-axis ``jax.sharding.Mesh``; every device runs the same vmapped phases on its
own cameras inside ``jax.shard_map``, with no communication between devices (docs/scale.md).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

CAMERA_AXIS = "cameras"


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
            f"mesh must be a jax.sharding.Mesh (e.g. jaxgng.gng.cameras.camera_mesh()); got "
            f"{type(mesh).__name__}"
        )
    if len(mesh.axis_names) != 1:
        raise ValueError(
            f"mesh must have one axis (the camera axis); got axes {mesh.axis_names}: "
            "use jaxgng.gng.cameras.camera_mesh(devices)"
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
