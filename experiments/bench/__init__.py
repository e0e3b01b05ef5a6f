"""Benchmarks and checks of speed, memory and accelerators: ``python -m experiments.bench.NAME``."""
