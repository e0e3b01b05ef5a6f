"""jaxgng.io.units: the length units of a cloud, told from its extent."""

import numpy as np
import pytest

from jaxgng.io.units import cloud_extent, guess_units, to_metres


def test_units_are_told_from_the_extent():
    from jaxgng.scenes.synthetic import room_cloud

    room = room_cloud(3000, seed=0)  # 5 x 4 x 2.6 m
    assert 3.5 < cloud_extent(room) <= 5.0  # the 1st-99th percentile of x
    assert guess_units(room) == "m"
    millimetres = room.copy()
    millimetres[:, :3] *= 1000
    assert guess_units(millimetres) == "mm"
    scaled = room.copy()
    scaled[:, :3] *= 100
    assert guess_units(scaled) == "cm"
    np.testing.assert_allclose(to_metres(scaled, "cm")[:, :3], room[:, :3], rtol=1e-6)
    np.testing.assert_array_equal(to_metres(scaled, "cm")[:, 3:], room[:, 3:])
    # a few stray far points do not make a room look like millimetres
    stray = np.concatenate([room[:, :3], np.full((10, 3), 5000.0, np.float32)])
    assert guess_units(stray) == "m"
    with pytest.raises(ValueError, match="units must be one of"):
        to_metres(room, "km")
