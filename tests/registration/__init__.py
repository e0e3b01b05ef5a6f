"""Tests of jaxgng.registration."""
