"""The tests of jaxgng, one folder per package (tests/conftest.py, tests/helpers.py)."""
