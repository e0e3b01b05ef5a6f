"""GNGConfig.max_points: a cloud above it is fitted on a random sample (fitting.sample_cloud)."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxgng
from jaxgng.gng.fitting import sample_cloud
from jaxgng.scenes.synthetic import room_cloud

SMALL = jaxgng.GNGConfig(max_nodes=64, n_starts=4, n_phases=3, chunk_size=128)
FIELDS = ("weights", "error", "active", "edges", "fresh")


def same_map(a, b) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))) for f in FIELDS)


def test_max_points_is_validated():
    assert jaxgng.GNGConfig().max_points == 1_310_720
    jaxgng.GNGConfig(max_points=None)
    jaxgng.GNGConfig(max_points=3200)  # n_starts * 2^n_phases: the fewest a fit needs
    for bad in (3199, 0, -5, 1.5e6, True, "1000000"):
        with pytest.raises(ValueError, match="max_points"):
            jaxgng.GNGConfig(max_points=bad)
    with pytest.raises(ValueError, match="max_points"):
        dataclasses.replace(SMALL, max_points=SMALL.min_points - 1)


def test_sample_is_the_cloud_up_to_max_points_and_a_seeded_subset_above():
    cloud = room_cloud(5000, seed=1)
    key = jax.random.key(7)
    cfg = dataclasses.replace(SMALL, max_points=5000)
    assert sample_cloud(cloud, key, cfg) is cloud  # at the limit: every point, the paper's fit
    assert sample_cloud(cloud, key, dataclasses.replace(SMALL, max_points=None)) is cloud
    cfg = dataclasses.replace(SMALL, max_points=1234)
    sample = sample_cloud(cloud, key, cfg)
    assert sample.shape == (1234, cloud.shape[1]) and sample.dtype == cloud.dtype
    # rows of the cloud, each once, in input order
    rows = np.flatnonzero(np.isin(np.arange(len(cloud)), _rows_of(cloud, sample)))
    assert len(rows) == 1234
    np.testing.assert_array_equal(cloud[rows], sample)
    np.testing.assert_array_equal(sample_cloud(cloud, key, cfg), sample)  # same key, same rows
    other = sample_cloud(cloud, jax.random.key(8), cfg)
    assert not np.array_equal(other, sample)


def _rows_of(cloud, sample):
    """The row indices of ``sample``'s rows in ``cloud`` (rows of a room cloud are distinct)."""
    lookup = {row.tobytes(): i for i, row in enumerate(cloud)}
    rows = [lookup[row.tobytes()] for row in sample]
    assert len(set(rows)) == len(rows)
    assert rows == sorted(rows)
    return rows


def test_sampled_fit_is_the_fit_of_its_sample_bit_for_bit():
    cloud = room_cloud(6000, seed=2)
    cfg = dataclasses.replace(SMALL, max_points=2000)
    state, info = jaxgng.fit(cloud, seed=3, config=cfg, return_info=True)
    assert int(info.n_points) == 6000 and int(info.n_learned) == 2000
    sample = sample_cloud(cloud, jax.random.key(3), cfg)
    alone = jaxgng.fit(sample, seed=3, config=dataclasses.replace(cfg, max_points=None))
    assert same_map(state, alone)
    # a cloud below the limit is fitted as it always was
    small = cloud[:1500]
    below = jaxgng.fit(small, seed=3, config=cfg)
    assert same_map(
        below, jaxgng.fit(small, seed=3, config=dataclasses.replace(cfg, max_points=None))
    )


def test_fit_batch_samples_each_camera_as_fit_does():
    big, small = room_cloud(6000, seed=4), room_cloud(1500, seed=5)
    cfg = dataclasses.replace(SMALL, max_points=2000)
    points, valid = jaxgng.pad_clouds([big, small])
    state, info = jaxgng.fit_batch(points, valid, seeds=[0, 1], config=cfg, return_info=True)
    np.testing.assert_array_equal(info.n_points, [6000, 1500])
    np.testing.assert_array_equal(info.n_learned, [2000, 1500])
    for c, cloud in enumerate((big, small)):
        assert same_map(jaxgng.select(state, c), jaxgng.fit(cloud, seed=c, config=cfg))


def test_sampled_fit_keeps_the_quantization_error_within_one_percent():
    # 150k points of a room, 256 nodes: a sample of 65,536 (256 points per node; the default
    # keeps 655 per node of a 2000-node map) against every point, QE over the whole cloud,
    # mean of 2 seeds (measured 1.003x over 3 seeds)
    cloud = room_cloud(150_000, seed=0)
    base = jaxgng.GNGConfig(max_nodes=256, n_starts=8, n_phases=4)
    qe = {}
    for limit in (65_536, None):
        cfg = dataclasses.replace(base, max_points=limit)
        maps = [jaxgng.fit(cloud, seed=seed, config=cfg) for seed in range(2)]
        qe[limit] = np.mean(
            [jaxgng.quantization_error(cloud, jaxgng.export_graph(s)[0]) for s in maps]
        )
    assert qe[65_536] <= 1.01 * qe[None]


# The smoke run of experiments.bench.large_clouds is in tests/test_experiments.py.
