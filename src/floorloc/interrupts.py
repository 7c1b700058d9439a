"""Ctrl-C and SIGTERM as exceptions a run ends on, held back while a writer is in the middle of a write.

``handled()`` (the CLI's, around a command that writes a file as it runs) makes SIGINT raise KeyboardInterrupt,
as Python's own handler does, and SIGTERM ``Terminated``, a KeyboardInterrupt: every ``except KeyboardInterrupt``
that ends a run cleanly (``live``'s loop, a replay) ends it the same way on SIGTERM.  Inside ``held()`` a signal
is held and raised as the block ends: code there must not be cut (a frame being logged to the MCAP writer of
``foxglove-sdk``, which calls back into Python to write; cut inside that call, the writer is broken for good and
the file cannot be finished).  A second signal while one is held is raised at once: a write that hangs (a FIFO
nobody reads) can still be left.

Signals are handled in the main thread only; ``held()`` in another thread holds nothing.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

#: The exit status of a command ended by SIGTERM (the shell's 128 + 15).
EXIT_TERMINATED = 128 + signal.SIGTERM
#: ... and by Ctrl-C (128 + 2).
EXIT_INTERRUPTED = 128 + signal.SIGINT


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be."""


_depth = 0
_pending: KeyboardInterrupt | None = None


def _raise(signum, frame) -> None:
    global _pending
    exc = Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()
    if _depth and _pending is None:
        _pending = exc
        return
    raise exc


@contextlib.contextmanager
def handled() -> Iterator[None]:
    """SIGINT and SIGTERM raise (KeyboardInterrupt, ``Terminated``) while the block runs, except inside
    ``held()``; the handlers before are put back after.  Outside the main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {s: signal.signal(s, _raise) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)  # None: one set outside Python


@contextlib.contextmanager
def held() -> Iterator[None]:
    """A block a signal does not cut: one that comes meanwhile is raised when it ends (see the module)."""
    global _depth, _pending
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0 and _pending is not None:
            exc, _pending = _pending, None
            raise exc


def terminated(exc: BaseException | None) -> bool:
    """Whether exc (or what it was raised from: click's Abort) is SIGTERM's ``Terminated``."""
    while exc is not None:
        if isinstance(exc, Terminated):
            return True
        exc = exc.__cause__ or exc.__context__
    return False
