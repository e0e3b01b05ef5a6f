"""Where the shared test data lives: ``$JAXGNG_DATA`` or ``../shared/data`` beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path


def data_dir() -> Path | None:
    """The data folder, or None when it is not there."""
    env = os.environ.get("JAXGNG_DATA")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve().parent.parent
    candidates += [here.parent / "shared" / "data", Path.cwd().parent / "shared" / "data"]
    for candidate in candidates:
        if (candidate / "README.md").is_file():
            return candidate
    return None


def require_data_dir() -> Path:
    """The data folder; FileNotFoundError naming the fix when it is missing."""
    found = data_dir()
    if found is None:
        raise FileNotFoundError(
            "test data not found: set JAXGNG_DATA to the shared data folder "
            "(the one holding clouds/ and 7scenes_redkitchen/)"
        )
    return found
