"""Tests of jaxgng.analysis."""
