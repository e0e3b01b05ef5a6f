"""Tests of jaxgng.viz."""
