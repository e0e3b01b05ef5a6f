"""Progress callbacks: the one helper that calls one when given."""

from __future__ import annotations


def report(progress, **event):
    """Call ``progress(event)`` when a progress callback is given."""
    if progress is not None:
        progress(event)
