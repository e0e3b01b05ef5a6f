"""Deprecated spellings of public names: one way to keep an old keyword or attribute working.

jaxgng spells colour ``color`` in public names (the spelling of Open3D, matplotlib and ROS,
which users combine it with); the names spelled ``colour_*`` before are kept as aliases that
warn once per name (``DeprecationWarning``) and go in a later release.
"""

from __future__ import annotations

import functools
import warnings

_WARNED: set[str] = set()


def warn_renamed(old: str, new: str, stacklevel: int = 3) -> None:
    """Warn that ``old`` is now ``new`` (once per process and name)."""
    if old in _WARNED:
        return
    _WARNED.add(old)
    warnings.warn(
        f"{old} is now spelled {new} (CHANGELOG.md); the old name is an alias that a later "
        "release removes",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def renamed_fields(renames: dict[str, str]):
    """A class decorator for a frozen dataclass: its constructor (and so ``dataclasses.replace``)
    takes each old field name of ``renames`` (old -> new) for the new one, and reading the old
    attribute gives the new field; both warn once."""

    def decorate(cls):
        init = cls.__init__

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            for old, new in renames.items():
                if old in kwargs:
                    # with both, the old name wins: dataclasses.replace(x, old=v) passes every
                    # field of x by its new name beside the change
                    warn_renamed(f"{cls.__name__}.{old}", f"{cls.__name__}.{new}")
                    kwargs[new] = kwargs.pop(old)
            init(self, *args, **kwargs)

        cls.__init__ = __init__
        for old, new in renames.items():

            def read(self, old=old, new=new):
                warn_renamed(f"{type(self).__name__}.{old}", f"{type(self).__name__}.{new}")
                return getattr(self, new)

            setattr(cls, old, property(read, doc=f"Deprecated alias of ``{new}``."))
        return cls

    return decorate


def renamed_function(function, old: str):
    """``function`` under its old name ``old``: the same call, with a warning once."""

    @functools.wraps(function)
    def alias(*args, **kwargs):
        warn_renamed(old, function.__name__)
        return function(*args, **kwargs)

    alias.__name__ = old
    alias.__doc__ = f"Deprecated alias of ``{function.__name__}``."
    return alias
