"""Damage-equivalent loads by rainflow counting (uses the maintained ``fatpack`` library).

``DEL = (sum_i n_i * S_i**m / N_eq)**(1/m)`` with the rainflow ranges ``S_i`` (full cycles, half
cycles counted as in fatpack's residue handling), Woehler exponent ``m`` and ``N_eq`` equivalent
cycles, by default one per second of the record (a 1 Hz DEL). This module imports no JAX so that it
can run in a worker process beside the simulation.
"""

from __future__ import annotations

import numpy as np


def damage_equivalent_load(series, m: float, n_eq: float) -> float:
    """1-D load history -> DEL (same unit as the load)."""
    import fatpack

    y = np.asarray(series, dtype=np.float64)
    if y.size < 3 or not np.all(np.isfinite(y)) or np.ptp(y) == 0.0:
        return 0.0 if np.all(np.isfinite(y)) else float("nan")
    d = np.diff(y)
    d = d[d != 0]
    turning = int(np.sum(d[1:] * d[:-1] < 0))
    try:
        ranges = fatpack.find_rainflow_ranges(y) if turning >= 2 else None
    except IndexError:  # fatpack cannot handle a history with too few reversals
        ranges = None
    if ranges is None:
        # at most one interior turning point: the history is (one or two) half cycles
        half = [np.ptp(y)] if turning == 0 else [y.max() - y[0] if d[0] > 0 else y[0] - y.min(),
                                                   y.max() - y[-1] if d[0] > 0 else y[-1] - y.min()]
        return float((0.5 * np.sum(np.asarray(half) ** m) / n_eq) ** (1.0 / m))
    if ranges.size == 0:
        return 0.0
    return float((np.sum(ranges**m) / n_eq) ** (1.0 / m))


def damage_equivalent_loads(histories, m: float, n_eq: float) -> np.ndarray:
    """Rows of load histories ``(n, T)`` -> DELs ``(n,)``."""
    return np.array([damage_equivalent_load(row, m, n_eq) for row in np.asarray(histories)])


def chunk_dels(shaft, tower, m_shaft, m_tower, n_eq):
    """DELs of the shaft torque and the tower-base moment of one chunk (worker entry point)."""
    return damage_equivalent_loads(shaft, m_shaft, n_eq), damage_equivalent_loads(tower, m_tower, n_eq)
