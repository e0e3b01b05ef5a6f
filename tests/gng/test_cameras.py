"""jaxgng.gng.cameras: the mesh is checked, and the camera axis sharded over 4 forced CPU
devices gives the unsharded maps, bit for bit.

XLA_FLAGS must be set before jax is imported, so the sharding check runs in a fresh
interpreter.
"""

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import jaxgng
from jaxgng.gng.cameras import camera_mesh, check_mesh
from tests.helpers import TINY, sheet

CHECK = textwrap.dedent(
    """
    import jax
    import numpy as np

    jax.config.update("jax_numpy_rank_promotion", "raise")
    jax.config.update("jax_numpy_dtype_promotion", "strict")

    import jaxgng
    from jaxgng.gng import fitting
    from jaxgng.gng.cameras import camera_mesh, camera_sharding

    assert jax.device_count() == 4, jax.devices()
    tiny = jaxgng.GNGConfig(
        max_nodes=48, n_starts=4, n_phases=2, learnings_per_phase=1, max_epochs=4, chunk_size=128
    )

    def sheet(seed, n):
        rng = np.random.default_rng(seed)
        a = rng.uniform(-1, 1, (n, 2))
        xyz = np.c_[a, 0.2 * np.sin(2 * a[:, 0])]
        rgb = (xyz - xyz.min(0)) / np.ptp(xyz, 0)
        return np.c_[xyz, rgb].astype(np.float32)

    # 5 cameras over 4 devices: the batch is topped up to 8 and the extra maps dropped.
    clouds = [sheet(s, 1000 + 60 * s) for s in range(5)]
    points, valid = jaxgng.pad_clouds(clouds)
    seeds = [7, 8, 9, 10, 11]
    mesh = camera_mesh()
    plain, plain_info = jaxgng.fit_batch(points, valid, seeds=seeds, config=tiny, return_info=True)
    shard, shard_info = jaxgng.fit_batch(
        points, valid, seeds=seeds, config=tiny, mesh=mesh, return_info=True
    )
    for name in ("weights", "error", "active", "edges", "fresh"):
        a, b = np.asarray(getattr(plain, name)), np.asarray(getattr(shard, name))
        assert a.shape == b.shape == (5,) + a.shape[1:], (name, a.shape, b.shape)
        assert np.array_equal(a, b), name
    assert np.array_equal(plain_info.nodes, shard_info.nodes)
    assert np.array_equal(plain_info.epochs, shard_info.epochs)
    assert (plain_info.nodes > 3 * tiny.n_starts).all(), plain_info.nodes

    # The work really is split: each device holds and computes 2 of the 8 cameras.
    padded = np.concatenate([points, points[:3]])
    masks = np.concatenate([valid, valid[:3]])
    keys = jax.random.split(jax.random.key(0), 8)
    placed = [jax.device_put(x, camera_sharding(mesh)) for x in (padded, masks, keys)]
    _, _, state, _, _ = fitting._start_batch(*placed, cfg=tiny, mesh=mesh)
    shards = state.weights.addressable_shards
    assert len({s.device for s in shards}) == 4 and all(s.data.shape[0] == 2 for s in shards)
    print("sharded == unsharded on", jax.device_count(), "devices")
    """
)


@pytest.mark.slow  # over 30 s: in `python -m pytest -q -n 2 -m slow` (README)
def test_sharded_equals_unsharded_on_four_cpu_devices(tmp_path):
    script = tmp_path / "check_sharding.py"
    script.write_text(CHECK)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    env["JAX_PLATFORMS"] = "cpu"
    result = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=400, env=env
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert "sharded == unsharded on 4 devices" in result.stdout


def test_mesh_is_checked():
    with pytest.raises(TypeError, match="Mesh"):
        check_mesh(jax.devices())
    two_axes = jax.sharding.Mesh(np.array(jax.devices()[:1]).reshape(1, 1), ("a", "b"))
    with pytest.raises(ValueError, match="one axis"):
        jaxgng.fit_batch(sheet(0, 1100)[None], config=TINY, mesh=two_axes)
    with pytest.raises(ValueError, match="at least one device"):
        camera_mesh([])
    assert camera_mesh().axis_names == ("cameras",)
