"""Tests of jaxgng._compile."""
