"""Tests of jaxgng._util."""
