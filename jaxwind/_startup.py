"""The command line's first seconds: Ctrl-C (or SIGTERM, SIGHUP) while the heavy modules (JAX,
pandas) import ends ``jaxwind`` with one line and no traceback of the import machinery.

``jaxwind/__init__.py`` calls ``install()`` before it imports anything heavy; it acts only when the
process is the ``jaxwind`` command (the console script, or ``python -m jaxwind.cli``), never in a
user's Python session. ``cli.main`` replaces these handlers with its own once it runs.
"""

from __future__ import annotations

import os
import signal
import sys

#: The signals that stop the command (each ends it with exit code 128 + its number).
STOP_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None)


def is_command_line() -> bool:
    """Whether this process is the ``jaxwind`` command (not ``import jaxwind`` in user code)."""
    argv0 = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if argv0 in ("jaxwind", "jaxwind.exe", "jaxwind-script.py"):
        return True
    return argv0 == "-m" and "jaxwind.cli" in getattr(sys, "orig_argv", ())


def _stop_while_starting(signum, frame):  # pragma: no cover - runs in a subprocess (tests/test_stopping.py)
    name = signal.Signals(signum).name
    os.write(2, f"jaxwind: stopped ({name}) while starting; nothing was run or written\n".encode())
    os._exit(128 + signum)


def install() -> None:
    """In the ``jaxwind`` command: a stop signal ends it at once with one line (a signal that the
    shell set to be ignored stays ignored)."""
    if not is_command_line():
        return
    # jaxlib 0.10.1 logs two C++ error lines each time it loads a program from the persistent
    # compilation cache on CPU (jax-ml/jax#38445; the program is used all the same), which the studies
    # use by default: the command keeps XLA's C++ log to fatal messages unless the user set a level
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    for sig in STOP_SIGNALS:
        try:
            if signal.getsignal(sig) in (signal.default_int_handler, signal.SIG_DFL):
                signal.signal(sig, _stop_while_starting)
        except (ValueError, OSError):  # pragma: no cover - not the main thread
            return
