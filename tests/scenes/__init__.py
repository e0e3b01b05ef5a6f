"""Tests of jaxgng.scenes."""
