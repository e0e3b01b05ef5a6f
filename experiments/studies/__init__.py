"""One-off studies of the algorithm's and the calibration's choices.

Each runs as ``python -m experiments.studies.NAME`` from the repository root.
"""
