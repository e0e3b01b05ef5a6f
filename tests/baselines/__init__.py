"""Tests of jaxgng.baselines."""
