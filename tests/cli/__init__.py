"""Tests of jaxgng.cli."""
