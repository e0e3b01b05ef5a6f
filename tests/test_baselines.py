"""Baselines of Tables 4 and 5: Fritzke's GNG against a numpy loop, coverage, count searches."""

import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from reference_gng import reference_gng

import jaxgng
from jaxgng.baselines import (
    StandardGNGConfig,
    dbl_gng,
    octree_to_count,
    standard_gng,
    voxel_to_count,
)
from jaxgng.baselines.standard import _epoch, initial_carry
from jaxgng.synthetic import room_cloud

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def room():
    return room_cloud(4000, seed=3)


def random_subset_qe(cloud, n, seed=0):
    """The QE of n points drawn at random from the cloud: a map must cover at least as well."""
    rows = np.random.default_rng(seed).choice(len(cloud), n, replace=False)
    return jaxgng.quantization_error(cloud, cloud[rows])


def check_graph(state, cloud):
    nodes, edges = jaxgng.export_graph(state)
    assert np.isfinite(np.asarray(state.weights)).all()
    adjacency = np.asarray(state.edges)
    active = np.asarray(state.active)
    assert (adjacency == adjacency.T).all() and not adjacency.diagonal().any()
    assert not adjacency[~active].any()
    assert len(edges) and edges.max() < len(nodes)
    return nodes


@pytest.mark.parametrize("seed", [0, 1])
def test_standard_gng_matches_numpy_reference_step_for_step(seed):
    rng = np.random.default_rng(seed)
    samples = rng.uniform(size=(900, 3)).astype(np.float32)
    cfg = StandardGNGConfig(max_nodes=24, max_age=12, insert_every=30)
    carry = initial_carry(jnp.asarray(samples[0]), jnp.asarray(samples[1]), cfg.max_nodes)
    order = jnp.arange(len(samples), dtype=jnp.int32)
    carry = _epoch(carry, jnp.asarray(samples), order, cfg)
    w, err, active, age = reference_gng(
        samples[0].astype(np.float64),
        samples[1].astype(np.float64),
        samples.astype(np.float64),
        cfg,
        cfg.max_nodes,
    )
    np.testing.assert_array_equal(np.asarray(carry.active), active)
    assert active.sum() == cfg.max_nodes  # the run grew to capacity and kept deleting edges
    np.testing.assert_array_equal(
        np.asarray(carry.ages()), np.where(active[:, None] & active, age, -1)
    )
    np.testing.assert_allclose(np.asarray(carry.weights)[active], w[active], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(carry.error)[active], err[active], rtol=1e-3, atol=1e-6)


def test_standard_gng_reaches_target_and_covers(room):
    cfg = StandardGNGConfig(max_nodes=150)
    state, info = standard_gng(room, seed=0, config=cfg, return_info=True)
    nodes = check_graph(state, room)
    assert info.reached_capacity and len(nodes) == 150
    assert jaxgng.quantization_error(room, nodes) < random_subset_qe(room, 150)
    again = standard_gng(room, seed=0, config=cfg)
    np.testing.assert_array_equal(np.asarray(again.weights), np.asarray(state.weights))


def test_dbl_gng_reaches_target_and_covers(room):
    cfg = jaxgng.GNGConfig(max_nodes=150, n_starts=10)
    state, info = dbl_gng(room, seed=0, config=cfg, return_info=True)
    nodes = check_graph(state, room)
    assert info.reached_capacity and len(nodes) >= 150
    assert jaxgng.quantization_error(room, nodes) < random_subset_qe(room, len(nodes))


def test_bad_input_names_the_fix(room):
    with pytest.raises(ValueError, match=r"\[D, 3\]"):
        standard_gng(room[:, :4])
    with pytest.raises(TypeError, match="StandardGNGConfig"):
        standard_gng(room, config=jaxgng.GNGConfig())
    with pytest.raises(ValueError, match="eps_winner"):
        StandardGNGConfig(eps_winner=2.0)
    with pytest.raises(ValueError, match="time_limit_s"):
        dbl_gng(room, time_limit_s=-1)
    with pytest.raises(ValueError, match="needs at least"):
        standard_gng(room[:10])
    with pytest.raises(ValueError, match="target"):
        voxel_to_count(room, 10**6)


def test_voxel_and_octree_land_within_two_percent(room):
    voxel = voxel_to_count(room, 300)
    assert abs(len(voxel.points) - 300) <= 6
    octree = octree_to_count(room, 300)
    assert abs(len(octree.points) - 300) <= 6
    for got in (voxel.points, octree.points):
        assert got.shape[1] == 6 and np.isfinite(got).all()


@pytest.mark.parametrize("script", ["table4_gng_methods.py", "table5_voxel_octree.py"])
def test_experiment_smoke(script, tmp_path):
    result = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), "--smoke", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "| method |" in result.stdout
    assert list(tmp_path.glob("*.json")) and list(tmp_path.glob("*.png"))
