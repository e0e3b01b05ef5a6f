"""Tests of jaxgng.gng."""
