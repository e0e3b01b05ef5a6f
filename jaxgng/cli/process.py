"""What the ``jaxgng`` program sets up for its whole process (standard library only): Ctrl-C
that means stop, whenever it comes, and warnings as one ``jaxgng: warning: ...`` line.

Python raises ``KeyboardInterrupt`` wherever the main thread happens to be, and in two places
that loses it: inside a garbage-collection callback (JAX registers one; Python prints
"Exception ignored in ..." and carries on) and inside the import of an extension module (Open3D's
import then fails as "initialization failed"). So the command line remembers every SIGINT in a
flag as well: ``check()`` after each stage and before the outputs are moved into place raises
``KeyboardInterrupt`` when one came, and ``main`` treats any error while the flag is set as the
interrupt (exit 130, "interrupted", no output written). While the outputs are moved into place
(``deferred()``) a SIGINT is only noted, so that the moves are not cut half-way.

The ``jaxgng`` program (``jaxgng_cli.py``) sets this up before importing JAX, so the first
second is covered too; it loads this file without importing the ``jaxgng`` package.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import warnings

EXIT_INTERRUPTED = 130
_state = {"interrupted": False, "deferred": 0, "installed": False}


def _on_sigint(signum, frame):
    _state["interrupted"] = True
    if not _state["deferred"]:
        raise KeyboardInterrupt


def _unraisable(hook):
    def quiet(unraisable):
        if isinstance(unraisable.exc_value, KeyboardInterrupt):  # raised in a gc callback
            _state["interrupted"] = True
            return
        if _state["interrupted"]:  # the clean-up of what the interrupt cut (a half-written zip)
            return
        hook(unraisable)

    return quiet


def install() -> None:
    """Note every SIGINT in the flag (and still raise ``KeyboardInterrupt``); once per process,
    from the main thread (elsewhere: nothing is changed)."""
    if _state["installed"] or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return  # someone chose how SIGINT is handled (an embedding program, SIG_IGN): keep it
    signal.signal(signal.SIGINT, _on_sigint)
    sys.unraisablehook = _unraisable(sys.unraisablehook)
    _state["installed"] = True


def interrupted() -> bool:
    """Whether a SIGINT came since the program started (or since ``reset``)."""
    return _state["interrupted"]


def check() -> None:
    """Raise ``KeyboardInterrupt`` when a SIGINT came, even one that Python swallowed."""
    if _state["interrupted"]:
        raise KeyboardInterrupt


def reset() -> None:
    """Forget an earlier SIGINT (``main`` called again in one process, as tests do)."""
    _state["interrupted"] = False


@contextlib.contextmanager
def deferred():
    """A block that a SIGINT does not cut: it is noted, and ``check`` raises it afterwards."""
    _state["deferred"] += 1
    try:
        yield
    finally:
        _state["deferred"] -= 1


def show_warning(message, category, filename, lineno, file=None, line=None):
    """``warnings.showwarning`` as one line, ``jaxgng: warning: <message>`` on stderr (no
    category, source path or source line: they mean nothing to a user of the command)."""
    text = " ".join(str(message).split())
    try:
        print(f"jaxgng: warning: {text}", file=sys.stderr if file is None else file)
    except OSError:  # stderr closed: a warning is not worth failing for
        pass


@contextlib.contextmanager
def warnings_as_lines():
    """A block whose warnings are shown by ``show_warning``."""
    with warnings.catch_warnings():
        warnings.showwarning = show_warning
        yield
