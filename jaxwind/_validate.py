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
