"""The Kinect-like depth noise model against the statistics of its own formula."""

import math

import numpy as np
import pytest

from jaxgng.scenes.depth_noise import KinectNoise, add_kinect_noise


def _normal_cdf(x):
    return 0.5 * (1.0 + np.vectorize(math.erf)(np.asarray(x) / math.sqrt(2.0)))


def test_a_plane_gives_the_quantised_disparity_levels_with_their_probabilities():
    z = 2.0
    depth = np.full((480, 640), int(z * 1000), np.uint16)
    noise = KinectNoise()
    out = add_kinect_noise(depth, seed=3)
    assert out.dtype == np.uint16 and out.shape == depth.shape and np.all(out > 0)
    # one measurement per 2 x 2 block
    blocks = out.reshape(240, 2, 320, 2)
    assert np.all(blocks == blocks[:, :1, :, :1])
    # each value is baseline_focal / (k step), rounded to millimetres
    samples = out[::2, ::2].astype(np.float64) / 1000.0
    levels = np.round(noise.baseline_focal / samples / noise.disparity_step).astype(int)
    np.testing.assert_allclose(
        noise.baseline_focal / (levels * noise.disparity_step), samples, atol=0.0006
    )
    # P(k) = Phi(((k + 1/2) q - d) / s) - Phi(((k - 1/2) q - d) / s), d = B / z
    disparity, step, sigma = noise.baseline_focal / z, noise.disparity_step, noise.disparity_sigma
    ks = np.arange(levels.min() - 1, levels.max() + 2)
    expected = _normal_cdf(((ks + 0.5) * step - disparity) / sigma) - _normal_cdf(
        ((ks - 0.5) * step - disparity) / sigma
    )
    observed = np.array([np.mean(levels == k) for k in ks])
    assert np.max(np.abs(observed - expected)) < 0.01
    # the depth step at 2 m: z^2 q / B = 14 mm
    steps = np.diff(np.unique(samples))
    assert steps.size and np.all(np.abs(steps - z * z * step / noise.baseline_focal) < 0.0015)


def test_the_lookup_jitter_has_its_standard_deviation_on_a_ramp():
    # depth rising by 1 mm per column: the jitter in x moves the value by 1 mm per pixel
    cols = np.arange(640)
    depth = np.tile(1000 + cols, (480, 1)).astype(np.uint16)
    exact = KinectNoise(jitter_px=0.5, disparity_sigma=0.0, disparity_step=1e-6)
    out = add_kinect_noise(depth, seed=1, noise=exact).astype(np.float64)
    nominal = depth[::2, ::2].astype(np.float64)
    shift = out[::2, ::2] - nominal  # mm, = the x jitter in pixels (bilinear on a ramp) ...
    inside = (cols[::2] > 4) & (cols[::2] < 630)
    # ... plus the rounding to whole millimetres (uniform: variance 1/12)
    assert abs(np.std(shift[:, inside]) - math.sqrt(0.5**2 + 1 / 12)) < 0.02
    assert abs(np.mean(shift[:, inside])) < 0.02
    # no jitter, no disparity noise: the clean depth at every block's first pixel
    none = KinectNoise(jitter_px=0.0, disparity_sigma=0.0, disparity_step=1e-6)
    still = add_kinect_noise(depth, seed=1, noise=none)
    np.testing.assert_array_equal(still[::2, ::2], depth[::2, ::2])


def test_holes_stay_holes_and_an_empty_neighbour_removes_the_measurement():
    depth = np.full((40, 60), 1500, np.uint16)
    depth[10:20, 10:20] = 0
    depth[5, 5] = 0
    depth[31, 31] = 65535  # saturated: no depth either
    out = add_kinect_noise(depth, seed=0, noise=KinectNoise(jitter_px=0.0))
    assert np.all(out[10:20, 10:20] == 0)
    # the block of rows / columns 4..5 reads pixels 4 and 5: one of its four is empty
    assert np.all(out[4:6, 4:6] == 0) and np.all(out[4:6, 6:8] > 0)
    assert np.all(out[30:32, 30:32] == 0)
    assert np.count_nonzero(out == 0) == 100 + 4 + 4


def test_the_same_seed_gives_the_same_image_and_another_seed_another():
    rng = np.random.default_rng(0)
    depth = rng.integers(800, 4000, size=(48, 64)).astype(np.uint16)
    a = add_kinect_noise(depth, seed=5)
    np.testing.assert_array_equal(a, add_kinect_noise(depth, seed=5))
    assert np.any(a != add_kinect_noise(depth, seed=6))
    # another unit: the same metres, in tenths of millimetres
    tenths = (depth.astype(np.int64) * 10).clip(0, 65534).astype(np.uint16)
    b = add_kinect_noise(tenths, seed=5, depth_scale=10000.0)
    np.testing.assert_allclose(b / 10.0, a, atol=0.51)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"depth": np.zeros((4, 4), np.float32)}, TypeError, "uint16"),
        ({"depth": np.zeros(16, np.uint16)}, ValueError, r"\[H, W\]"),
        ({"depth": np.zeros((1, 5), np.uint16)}, ValueError, "H, W >= 2"),
        ({"seed": 1.5}, TypeError, "seed"),
        ({"depth_scale": 0}, ValueError, "depth_scale"),
        ({"noise": "kinect"}, TypeError, "KinectNoise"),
    ],
)
def test_bad_input_is_named(kwargs, error, match):
    call = {"depth": np.ones((4, 4), np.uint16), **kwargs}
    depth = call.pop("depth")
    with pytest.raises(error, match=match):
        add_kinect_noise(depth, **call)


@pytest.mark.parametrize(
    "field, value",
    [
        ("jitter_px", -1.0),
        ("subsample", 0),
        ("subsample", 1.5),
        ("baseline_focal", 0.0),
        ("disparity_step", float("nan")),
        ("disparity_sigma", float("inf")),
    ],
)
def test_bad_noise_parameters_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        KinectNoise(**{field: value})
