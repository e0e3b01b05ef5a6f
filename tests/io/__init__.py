"""Tests of jaxgng.io."""
