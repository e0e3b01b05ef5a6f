"""Tests of jaxgng.calibration."""
