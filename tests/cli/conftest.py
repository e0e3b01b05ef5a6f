"""The command-line tests' fixture: refusals must come before any work."""

import pytest


def fit_must_not_run(*args, **kwargs):
    raise AssertionError("the fit ran although an input or an output was unusable")


@pytest.fixture
def no_work(monkeypatch):
    """Any fit (one map, or calibrate's build_map) fails the test: refusals come before it."""
    import jaxgng
    import jaxgng.calibration.build

    monkeypatch.setattr(jaxgng, "fit", fit_must_not_run)
    monkeypatch.setattr(jaxgng.calibration.build, "build_map", fit_must_not_run)
