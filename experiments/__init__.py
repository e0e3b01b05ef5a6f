"""The scripts behind the paper's tables, benchmarks and one-off studies (not installed).

Run each from the repository root as a module, e.g.
``python -m experiments.paper.table7_multicamera --smoke --out /tmp/t7``:

* ``experiments.paper``: Tables 4-7 of the paper;
* ``experiments.bench``: speed, memory and accelerator checks;
* ``experiments.studies``: one-off studies of the algorithm's and the calibration's choices;
* ``experiments._shared``: helpers the scripts share (pose errors, tables, JSON, paths).

Measured results: experiments/RESULTS.md.
"""
