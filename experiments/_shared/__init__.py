"""Helpers shared by the experiment scripts: pose metrics (``poses``), tables, JSON and child
processes (``results``), and the repository's paths."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the repository: ``python -m experiments...`` from here
EXPERIMENTS = ROOT / "experiments"
