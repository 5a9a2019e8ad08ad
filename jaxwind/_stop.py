"""Stop requests: Ctrl-C, SIGTERM and SIGHUP as the command line handles them.

A signal handler runs in the main thread between two bytecodes of whatever runs there, which may be
a finaliser or a garbage-collector callback (JAX's ``_xla_gc_callback``): an exception raised there
is printed as "Exception ignored in ..." and lost, and the run goes on. So the handler records the
request first and raises only outside such code; the main loops (the engine's segments, a study's
chunks, the end of a command) call ``check`` and raise it there."""

from __future__ import annotations

import signal
from typing import Optional

#: The signal number of the request not yet raised to the end (None: none).
_REQUESTED: Optional[int] = None

# code in which an exception would be swallowed: finalisers and gc callbacks
_SWALLOWING = ("__del__", "_xla_gc_callback")


class Stopped(KeyboardInterrupt):
    """A stop request raised (Ctrl-C: ``signum`` SIGINT, or SIGTERM/SIGHUP): the command ends like
    Ctrl-C (its ``finally`` blocks run, so threads and clusters it started end with it and finished
    chunks are kept); ``signum`` gives the exit code ``128 + signum``."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def request(signum: int) -> None:
    global _REQUESTED
    if _REQUESTED is None:
        _REQUESTED = int(signum)


def requested() -> Optional[int]:
    """The signal number of a stop request, or None."""
    return _REQUESTED


def clear() -> None:
    global _REQUESTED
    _REQUESTED = None


def check() -> None:
    """Raise ``Stopped`` when a stop was requested (from a main loop, where nothing swallows it)."""
    if _REQUESTED is not None:
        raise Stopped(_REQUESTED)


def _in_swallowing_code(frame) -> bool:
    while frame is not None:
        if frame.f_code.co_name in _SWALLOWING:
            return True
        frame = frame.f_back
    return False


def handler(signum, frame) -> None:
    """The signal handler: record the request, and raise it unless the main thread is inside a
    finaliser or a gc callback (then the next ``check`` raises it)."""
    request(signum)
    if not _in_swallowing_code(frame):
        raise Stopped(signum)


def install() -> dict:
    """``handler`` for SIGINT, SIGTERM and SIGHUP (a signal the shell set to be ignored stays
    ignored), from the main thread only; returns the handlers it replaced."""
    import threading

    old = {}
    if threading.current_thread() is not threading.main_thread():
        return old
    for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None and signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, handler)
    return old
