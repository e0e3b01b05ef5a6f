"""The paper's tables 4-7: ``python -m experiments.paper.table7_multicamera`` and its siblings."""
