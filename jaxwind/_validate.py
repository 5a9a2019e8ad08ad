"""Set-up checks of component fields, with messages that name the field and its allowed range."""

from __future__ import annotations

import numpy as np


def check_field(owner, name, value, lo=None, hi=None, lo_open=False, unit="", note=""):
    """Raise ``ValueError`` unless every element of ``value`` is finite and inside the interval
    (``lo`` open if ``lo_open``; ``None`` = unbounded). A traced value is not checked."""
    try:
        v = np.asarray(value, dtype=float)
    except Exception:  # traced inside jit or grad: nothing to check
        return
    ok = np.all(np.isfinite(v))
    if lo is not None:
        ok &= np.all(v > lo) if lo_open else np.all(v >= lo)
    if hi is not None:
        ok &= np.all(v <= hi)
    if not ok:
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        br = "(" if lo_open or lo is None else "["
        extra = f" ({note})" if note else ""
        raise ValueError(f"{owner} field {name} must be finite and in {br}{lo_s}, {hi_s}] {unit}{extra}, got {v}")


def registered_by() -> str:
    """Where the code that is registering something lives: ``"plugin <file>, line <n>"`` for the first
    caller outside jaxwind, ``"jaxwind"`` for jaxwind's own registrations (for the messages of the
    ``register_*`` functions)."""
    import sys
    from pathlib import Path

    package = Path(__file__).resolve().parent
    frame = sys._getframe(1)
    while frame is not None:
        path = Path(frame.f_code.co_filename)
        try:
            inside = path.resolve().is_relative_to(package)
        except (OSError, ValueError):
            inside = False
        if not inside and not frame.f_code.co_filename.startswith("<frozen"):
            return f"plugin {frame.f_code.co_filename}, line {frame.f_lineno}"
        frame = frame.f_back
    return "jaxwind"


def default_problem(default, lo=None, hi=None, allowed=None) -> str:
    """Why a parameter's default lies outside its own range ``[lo, hi]`` (or set ``allowed``), ``""``
    when it does not. A default of ``None`` (no value) is not checked."""
    if default is None:
        return ""
    if allowed is not None:
        return "" if default in allowed else f"is not one of its allowed values {sorted(map(str, allowed))}"
    if isinstance(default, (bool, np.bool_)) or isinstance(default, str):
        return ""
    try:
        v = np.asarray(default, dtype=float)
    except (TypeError, ValueError):
        return ""
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    if lo is not None and hi is not None and lo > hi:
        return f"has an empty range [{lo_s}, {hi_s}] (its lower bound above its upper)"
    ok = bool(np.all(np.isfinite(v)))
    if lo is not None:
        ok &= bool(np.all(v >= lo))
    if hi is not None:
        ok &= bool(np.all(v <= hi))
    return "" if ok else f"lies outside its own range [{lo_s}, {hi_s}]"
