"""One spelling of colour in public names: the ``colour_*`` names of before still work, and warn."""

import dataclasses

import numpy as np
import pytest

import jaxgng
from jaxgng._util import renamed
from jaxgng.calibration import MapOptions, color_fitness, colour_fitness
from jaxgng.calibration.joint import JointConfig
from jaxgng.calibration.options import resolve_options
from jaxgng.calibration.visibility import Agreement, VisibilityConfig


@pytest.fixture(autouse=True)
def warn_again(monkeypatch):
    monkeypatch.setattr(renamed, "_WARNED", set())  # each test sees its own first warning


def warns_once(match=None):
    """``pytest.warns`` after forgetting the names warned of (each warns once per process)."""
    renamed._WARNED.clear()
    return pytest.warns(DeprecationWarning, match=match)


def test_old_field_names_give_the_same_config_and_warn():
    with warns_once("JointConfig.colour_weight is now spelled"):
        old = JointConfig(colour_weight=0.5, colour_spread=0.03)
    assert old == JointConfig(color_weight=0.5, color_spread=0.03)
    assert hash(old) == hash(JointConfig(color_weight=0.5, color_spread=0.03))  # static args
    with warns_once("JointConfig.colour_weight"):
        assert old.colour_weight == 0.5
    assert not renamed._WARNED - {"JointConfig.colour_weight"}  # reading warned of that name
    with warns_once():
        assert VisibilityConfig(colour_tolerance=0.1).color_tolerance == 0.1
    with warns_once():
        assert Agreement(matched=4, color_matched=3).colour_matched == 3


def test_old_names_pass_through_replace_and_build_map_keywords():
    with warns_once():
        changed = dataclasses.replace(MapOptions(), min_colour_agreement=0.25)
    assert changed.min_color_agreement == 0.25
    with warns_once():
        resolved = resolve_options(None, {"min_colour_agreement": 0.2})  # build_map(**changes)
    assert resolved == MapOptions(min_color_agreement=0.2)
    with warns_once('score="color_fitness"'):
        assert MapOptions(score="colour_fitness") == MapOptions()
    with pytest.raises(TypeError, match="unknown options"):
        resolve_options(None, {"min_colour_agreements": 0.2})


def test_the_old_function_name_gives_the_same_score():
    rng = np.random.default_rng(0)
    source = np.c_[rng.uniform(0, 1, (200, 3)), rng.uniform(0, 1, (200, 3))].astype(np.float32)
    target = source + np.float32(0.001)
    target[:, 3:] = source[:, 3:]
    with warns_once("colour_fitness is now spelled color_fitness"):
        old = colour_fitness(source, target, np.eye(4), 0.01)
    assert old == color_fitness(source, target, np.eye(4), 0.01)
    assert jaxgng.calibration.colour_fitness.__name__ == "colour_fitness"
