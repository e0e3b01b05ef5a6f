"""A persistent XLA compilation cache, on by default, so a second process compiles nothing.

Every new Python process would otherwise compile the fit's programs again (10-15 s on a 2-core
CPU, most of a command-line fit). On ``import jaxgng`` the cache is turned on in

- ``$JAXGNG_CACHE_DIR`` when set (``off``, ``0`` or an empty value turns the cache off), else
- ``$XDG_CACHE_HOME/jaxgng/xla``, else ``~/.cache/jaxgng/xla``,

unless the user has configured JAX's own cache (``jax_compilation_cache_dir`` or
``$JAX_COMPILATION_CACHE_DIR``), which is then left as it is. Programs are cached whatever
their compile time, since the fit's small programs add up. JAX keys each entry by the program,
the JAX/XLA versions and the device, so a stale entry is never used. Beside it,
``jaxgng/programs.py`` stores the traced programs themselves, so that a later process skips
tracing too.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

_OFF = ("", "0", "off", "false", "no")


def default_cache_dir() -> Path | None:
    """The directory ``enable_default`` uses, or None when ``$JAXGNG_CACHE_DIR`` turns it off."""
    chosen = os.environ.get("JAXGNG_CACHE_DIR")
    if chosen is not None:
        return None if chosen.strip().lower() in _OFF else Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "jaxgng" / "xla"


def enable_default() -> Path | None:
    """Turn the persistent cache on (see the module docstring); returns the directory used.

    Returns None, changing nothing, when the cache is off or the user configured JAX's own.
    A directory that cannot be created turns the cache off rather than failing the import.
    """
    if jax.config.jax_compilation_cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    path = default_cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
