"""Loads and statistics: damage-equivalent loads by rainflow counting (the maintained ``fatpack``
library), per-channel statistics, lifetime scaling, and the aggregation over wind-speed bins.

Two DELs:

- ``damage_equivalent_load`` (and ``chunk_dels``, what ``jaxwind.montecarlo`` runs beside the
  simulation): the exact rainflow ranges ``S_i``, ``DEL = (sum_i S_i**m / N_eq)**(1/m)`` with the
  residue closed as fatpack does (each residue half cycle paired into a full cycle);
- ``del_binned``: pCrunch's convention (``pCrunch.FatigueParams.compute_del``, pCrunch 2.x): the ranges
  (fatpack ``find_rainflow_ranges(k=256)``), optionally Goodman-corrected with the channel's ultimate
  load (``S_eq = S/(1 - S_mean/S_ult)``, fatpack ``find_goodman_equivalent_stress``), counted in
  ``bins`` equal bins between the smallest and largest range (``find_range_count``), each bin at its
  midpoint: ``DEL = (sum_j n_j*S_j**m / N_eq)**(1/m)``; pCrunch's ``N_eq`` is the record's elapsed time
  in s (a 1 Hz DEL), ours too by default.

Lifetime: a short-term DEL of ``n_eq`` cycles over ``T`` seconds has the damage rate
``DEL**m * n_eq/T`` per s; over a lifetime of ``T_life`` (``lifetime_years`` of 365 days, pCrunch's
and IEC 61400-12-1's year) spent a fraction ``w_i`` in wind bin ``i``, the lifetime DEL at
``N_life`` equivalent cycles is

    DEL_life = ( (T_life/N_life) * availability * sum_i w_i * DEL_i**m * n_eq_i/T_i )**(1/m)

(``lifetime_del``). With 1 Hz short-term DELs and ``N_life = T_life * 1 Hz`` it is
``(availability * sum_i w_i*DEL_i**m)**(1/m)``; with the customary ``N_life = 1e7`` it grows by
``(T_life*1 Hz/1e7)**(1/m)``. (pCrunch's ``compute_total_fatigue`` weighs DELs linearly,
``sum_i w_i*DEL_i``, which is not damage-consistent; its damage sums are.)

This module imports no JAX: it runs in a thread (or a Dask worker) beside the simulation.
"""

from __future__ import annotations

import math
from typing import Dict, NamedTuple, Optional

import numpy as np

#: Seconds in a year of 365 days (pCrunch's lifetime factor; IEC 61400-12-1's 8760 h).
SECONDS_PER_YEAR = 365.0 * 24.0 * 3600.0
HOURS_PER_YEAR = 8760.0
#: Reference wind speeds Vref (m/s) of the IEC 61400-1 ed. 3 turbine classes (table 1).
IEC_CLASS_VREF = {"I": 50.0, "II": 42.5, "III": 37.5}


def _degenerate(y) -> bool:
    """A history without a range to count: too short, not finite, or constant."""
    return y.size < 3 or not np.all(np.isfinite(y)) or np.ptp(y) == 0.0


def _turning_points(y):
    """``(d, turning)``: the nonzero steps of ``y`` and the number of its interior turning points."""
    d = np.diff(y)
    d = d[d != 0]
    return d, int(np.sum(d[1:] * d[:-1] < 0))


def damage_equivalent_load(series, m: float, n_eq: float) -> float:
    """1-D load history -> DEL (same unit as the load), exact ranges (no binning)."""
    import fatpack

    y = np.asarray(series, dtype=np.float64)
    if _degenerate(y):
        return 0.0 if np.all(np.isfinite(y)) else float("nan")
    d, turning = _turning_points(y)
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


#: Lockstep iterations between two retirements of the finished rows in ``_rainflow_power_sums``.
_RETIRE_EVERY = 512


def _rainflow_power_sums(rev, lengths, m: float):
    """The four-point rainflow pass of ``fatpack.find_rainflow_cycles`` on many reversal sequences
    at once: row ``i`` of ``rev`` holds ``lengths[i]`` reversals. Every row advances in lockstep,
    one action per iteration (close the cycle ``(S1, S2)`` of the last four points where
    ``|S2 - S1| <= |S1 - S0|`` and ``|S2 - S1| <= |S3 - S2|``, else push the next reversal), so the
    rows' cycles are fatpack's, in its order. A row that can do neither is finished for good (its
    state no longer changes): every ``_RETIRE_EVERY`` iterations the finished rows leave the arrays
    once they are half of them, so that long rows do not drag short ones along. The stacks hold
    only the open points (the residue, a few dozen for a history counted in 64 classes), grown
    before each pass of ``_RETIRE_EVERY`` iterations to what the pass can push: a few MB for a
    chunk, not a copy of its reversals. Returns ``(sum of |S2 - S1|**m, cycles, residue,
    residue lengths)``, the residue of row ``i`` in ``residue[i, :lengths[i]]``."""
    n, width = rev.shape
    lengths = np.asarray(lengths, np.int64)
    # the reversals read column by column (each iteration reads every row's next one): (width + 1, n)
    rev_t = np.zeros((width + 1, n))
    rev_t[:width] = np.asarray(rev).T
    rows = np.arange(n)  # each row's index in the output
    top = np.zeros(n, np.int64)  # points on each stack
    nxt = np.zeros(n, np.int64)  # next reversal of each row
    power = np.zeros(n)
    cycles = np.zeros(n, np.int64)
    stack = np.zeros((n, 4))
    done_parts = []  # (rows, power, cycles, stack, top) of the rows retired so far
    while len(rows):
        k = len(rows)
        cap = int(top.max()) + _RETIRE_EVERY + 4  # a pass pushes at most one point per iteration
        if stack.shape[1] < cap:
            stack = np.concatenate([stack, np.zeros((k, cap - stack.shape[1]))], axis=1)
        idle = stack.shape[1] - 1  # the last column takes the writes of idle rows
        flat = stack.reshape(-1)
        rev_flat = rev_t.reshape(-1)
        base, cols = np.arange(k) * stack.shape[1], rows
        n_all = rev_t.shape[1]
        for _ in range(_RETIRE_EVERY):
            t = base + np.maximum(top, 4)
            s0, s1, s2, s3 = flat[t - 4], flat[t - 3], flat[t - 2], flat[t - 1]
            d2 = np.abs(s2 - s1)
            pop = (top >= 4) & (d2 <= np.abs(s1 - s0)) & (d2 <= np.abs(s3 - s2))
            push = ~pop & (nxt < lengths)
            act = pop | push
            if not act.any():
                break
            # a pop moves S3 into S1's place (S1 and S2 leave), a push writes the next reversal on top
            flat[base + np.where(pop, top - 3, np.where(push, top, idle))] = np.where(
                pop, s3, rev_flat[np.minimum(nxt, width) * n_all + cols])
            popped = np.flatnonzero(pop)
            power[popped] += d2[popped] ** m
            cycles += pop
            top += np.where(pop, -2, push)
            nxt += push
        done = ~act
        if done.all() or (done.any() and 2 * done.sum() >= k):
            done_parts.append((rows[done], power[done], cycles[done], stack[done], top[done]))
            keep = ~done
            rows, stack, lengths, top, nxt, power, cycles = (
                v[keep] for v in (rows, stack, lengths, top, nxt, power, cycles))
    res_width = max((p[3].shape[1] for p in done_parts), default=4)
    out = (np.zeros(n), np.zeros(n, np.int64), np.zeros((n, res_width)), np.zeros(n, np.int64))
    for r, p_, c_, st_, tp_ in done_parts:
        out[0][r], out[1][r], out[3][r] = p_, c_, tp_
        out[2][r, :st_.shape[1]] = st_
    return out


# --------------------------------------------------------------------------------------------
# The same count as compiled loops, one row after the other (Numba, when it is installed: the
# ``fast`` extra). ``_row_reversals_kernel`` is ``fatpack.find_reversals(row, 64)`` with the checks
# that send a row to the one-row function, ``_row_rainflow_kernel`` the four-point pass of
# ``_rainflow_power_sums`` on one row; the same arithmetic in the same order. The closed ranges
# are raised to m by NumPy (as the lockstep pass raises them) and summed in their order by
# ``_sums_kernel``, so the DELs are the NumPy path's bit for bit. A row is counted as soon as its
# reversals are found, in a buffer of its own, so a chunk's reversals are never all in memory.
# --------------------------------------------------------------------------------------------
def _row_reversals_kernel(row, k, bounds, rev):  # pragma: no cover - compiled by Numba
    """The reversals of ``row`` in ``rev[:n]``, returning ``n``; -1 when the row goes to the one-row
    function (fewer than 3 points, not finite, constant, fewer than two turning points, or fewer
    than two reversals, where fatpack raises). ``bounds`` is scratch of ``k + 4`` values."""
    n_t = row.shape[0]
    if n_t < 3:
        return -1
    ymin = ymax = v_prev = np.float64(row[0])  # float32 rows are counted in float64, as fatpack does
    turning = 0
    prev = 0.0
    for j in range(n_t):
        v = np.float64(row[j])
        if not np.isfinite(v):
            return -1
        ymin = min(ymin, v)
        ymax = max(ymax, v)
        if j > 0:
            d = v - v_prev
            if d != 0.0:
                if prev * d < 0.0:
                    turning += 1
                prev = d
        v_prev = v
    if ymax - ymin == 0.0 or turning < 2:
        return -1
    # fatpack's boundaries: np.linspace(ymin - dy, ymax + dy, k + 2), i.e. j*step + start, the last stop
    dy = (ymax - ymin) / (2.0 * k)
    start, stop = ymin - dy, ymax + dy
    step = (stop - start) / (k + 1)
    bounds[0] = -np.inf
    for j in range(k + 1):
        bounds[j + 1] = j * step + start
    bounds[k + 2] = stop
    bounds[k + 3] = np.inf
    d_y = bounds[2] - bounds[1]
    half = start + d_y / 2.0
    # z of each point (np.digitize: the number of boundaries <= y, from a guess within one); fatpack's
    # ix: the last point of each run of one class, then the first point of the last run; its
    # reversals: ix[0], each point of ix between a rise and a fall, and the first point of the last
    # run when the history turns after the last of them
    n_ix = 0
    z_prev = 0.0
    zc_a = zc_b = 0.0  # the last two points of ix
    n_rev = 0
    for j in range(n_t):
        v = np.float64(row[j])
        c = min(max(int(np.floor((v - start) / step)) + 1, 0), k + 2)
        while v < bounds[c]:
            c -= 1
        while v >= bounds[c + 1]:
            c += 1
        z = half + (c - 1) * d_y
        if j > 0 and z - z_prev != 0.0:  # point j - 1 ends a run: it joins ix
            if n_ix == 0:
                rev[0] = z_prev
                n_rev = 1
            elif n_ix >= 2 and (zc_b - zc_a) * (z_prev - zc_b) < 0.0:
                rev[n_rev] = zc_b
                n_rev += 1
            zc_a, zc_b = zc_b, z_prev
            n_ix += 1
        z_prev = z
    if n_ix >= 2 and (zc_b - zc_a) * (z_prev - zc_b) < 0.0:  # ix closes with the last run
        rev[n_rev] = zc_b
        n_rev += 1
    if n_rev < 2:
        return -1  # fatpack raises (revix[-2])
    if (rev[n_rev - 1] - rev[n_rev - 2]) * (z_prev - rev[n_rev - 1]) < 0.0:
        rev[n_rev] = z_prev
        n_rev += 1
    return n_rev


def _row_rainflow_kernel(rev, n_rev, stack, ranges, pos):  # pragma: no cover - compiled by Numba
    """The four-point pass of ``_rainflow_power_sums`` on ``rev[:n_rev]``, the same actions in the
    same order: the closed ranges ``|S2 - S1|`` in ``ranges[pos:pos + cycles]``, the residue in
    ``stack[:top]``; returns ``(cycles, top)``."""
    c = 0
    t = 0
    for nxt in range(n_rev + 1):
        while t >= 4:
            s0, s1, s2, s3 = stack[t - 4], stack[t - 3], stack[t - 2], stack[t - 1]
            d2 = abs(s2 - s1)
            if d2 <= abs(s1 - s0) and d2 <= abs(s3 - s2):
                ranges[pos + c] = d2
                c += 1
                stack[t - 3] = s3
                t -= 2
            else:
                break
        if nxt < n_rev:
            stack[t] = rev[nxt]
            t += 1
    return c, t


def _count_kernel(y, k, ranges, starts, cycles, residue, top):  # pragma: no cover - compiled by Numba
    """Every row of ``y``: its reversals (``_row_reversals_kernel``) counted at once
    (``_row_rainflow_kernel``), its ranges from ``ranges[starts[i]]`` on (``cycles[i]`` of them), its
    residue in ``residue[i, :top[i]]``; ``top[i]`` -1 for a row the caller counts with the one-row
    function (also where the residue is wider than ``residue``, which 64 classes never give)."""
    n, n_t = y.shape
    bounds = np.empty(k + 4)
    rev = np.empty(n_t + 1)
    stack = np.empty(n_t + 5)
    pos = 0
    for i in range(n):
        starts[i], cycles[i], top[i] = pos, 0, -1
        n_rev = _row_reversals_kernel(y[i], k, bounds, rev)
        if n_rev < 0:
            continue
        c, t = _row_rainflow_kernel(rev, n_rev, stack, ranges, pos)
        if t > residue.shape[1]:
            continue
        residue[i, :t] = stack[:t]
        cycles[i], top[i] = c, t
        pos += c


def _padded_rainflow_kernel(rev, lengths, ranges, starts, cycles, residue, top):  # pragma: no cover
    """``_row_rainflow_kernel`` on each row of ``rev`` (``lengths[i]`` reversals), ranges as in
    ``_count_kernel``."""
    n, width = rev.shape
    stack = np.empty(width + 5)
    pos = 0
    for i in range(n):
        c, t = _row_rainflow_kernel(rev[i], lengths[i], stack, ranges, pos)
        residue[i, :t] = stack[:t]
        starts[i], cycles[i], top[i] = pos, c, t
        pos += c


def _sums_kernel(powers, starts, cycles, out):  # pragma: no cover - compiled by Numba
    """``out[i]``: ``powers[starts[i]:starts[i] + cycles[i]]`` added one after the other from 0."""
    for i in range(out.shape[0]):
        p = 0.0
        for j in range(starts[i], starts[i] + cycles[i]):
            p += powers[j]
        out[i] = p


_KERNELS: Optional[dict] = None  # None until the first call of ``_kernels``


def _kernels() -> dict:
    """The compiled kernels by name (empty without Numba): compiled at the first call (in Numba's
    cache after that), releasing the GIL while they run; the per-row kernels first, so that the
    drivers call their compiled versions."""
    global _KERNELS
    if _KERNELS is None:
        try:
            import numba
        except ImportError:
            _KERNELS = {}
            return _KERNELS
        module, compiled = globals(), {}
        for name in ("_row_reversals_kernel", "_row_rainflow_kernel", "_count_kernel", "_padded_rainflow_kernel",
                     "_sums_kernel"):
            module[name] = compiled[name] = numba.njit(cache=True, nogil=True)(module[name])
        _KERNELS = compiled
    return _KERNELS


#: Widest residue the compiled count keeps per row (a 64-class history leaves at most about 130).
_RESIDUE_WIDTH = 512


def _power_sums(rev, lengths, m: float):
    """``_rainflow_power_sums`` (the same bits), by the compiled kernels when Numba is installed."""
    kernels = _kernels()
    if not kernels:
        return _rainflow_power_sums(rev, lengths, m)
    n = len(lengths)
    lengths = np.asarray(lengths, np.int64)
    ranges = np.empty(max(int(lengths.sum()) // 2 + 1, 1))  # at most one cycle per two reversals
    starts, cycles, top = (np.zeros(n, np.int64) for _ in range(3))
    residue = np.empty((n, max(rev.shape[1], 4)))
    kernels["_padded_rainflow_kernel"](np.ascontiguousarray(rev, np.float64), lengths, ranges, starts, cycles,
                                       residue, top)
    return _sums(ranges, starts, cycles, m, kernels), cycles, residue, top


def _sums(ranges, starts, cycles, m, kernels):
    """Each row's ``sum S_i**m`` in the order of its cycles, ``S_i**m`` by NumPy (the lockstep's power)."""
    power = np.zeros(len(starts))
    kernels["_sums_kernel"](ranges[:int(cycles.sum())] ** m, starts, cycles, power)  # the rows' ranges are contiguous
    return power


def _counted(y, m: float, n_eq: float, out):
    """``(power, cycles, residue, top, fast)`` of the rows of ``y`` that fatpack takes (``fast``);
    the others (see ``damage_equivalent_loads``) get their DEL in ``out`` from the one-row function."""
    kernels = _kernels()
    if kernels:
        y = np.ascontiguousarray(y)
        if y.dtype not in (np.float32, np.float64):
            y = y.astype(np.float64)
        n, n_t = y.shape
        ranges = np.empty(max(n * (n_t // 2 + 1), 1))  # a bound: only what is written is touched
        starts, cycles, top = (np.zeros(n, np.int64) for _ in range(3))
        residue = np.empty((n, _RESIDUE_WIDTH))
        kernels["_count_kernel"](y, 64, ranges, starts, cycles, residue, top)
        for i in np.flatnonzero(top < 0):
            out[i] = damage_equivalent_load(y[i], m, n_eq)
        return _sums(ranges, starts, cycles, m, kernels), cycles, residue, top, np.flatnonzero(top >= 0)
    import fatpack

    revs, fast = [], []
    for i, row in enumerate(y):
        row = np.asarray(row, np.float64)
        revs.append(np.zeros(0))
        if _degenerate(row) or _turning_points(row)[1] < 2:
            out[i] = damage_equivalent_load(row, m, n_eq)
            continue
        try:
            revs[-1] = fatpack.find_reversals(row, 64)[0]
        except IndexError:
            out[i] = damage_equivalent_load(row, m, n_eq)
            continue
        fast.append(i)
    return (*_rainflow_power_sums(*_padded(revs), m), np.asarray(fast, np.int64))


def _padded(seqs):
    """Sequences -> ``(array, lengths)``, each row zero-padded to the longest."""
    lengths = np.array([len(r) for r in seqs], np.int64)
    arr = np.zeros((len(seqs), max(int(lengths.max(initial=0)), 1)))
    for j, r in enumerate(seqs):
        arr[j, :len(r)] = r
    return arr, lengths


def damage_equivalent_loads(histories, m: float, n_eq: float) -> np.ndarray:
    """Rows of load histories ``(n, T)`` -> DELs ``(n,)``: ``damage_equivalent_load`` of every row,
    its rainflow count run on all rows at once (``_rainflow_power_sums``) with fatpack's reversals
    (``find_reversals``, 64 classes) and its closing of the residue (``concatenate_reversals`` of the
    residue with itself, counted again), so the ranges are those of ``fatpack.find_rainflow_ranges``;
    about 100x faster than counting row by row for a chunk of a thousand noisy 10 Hz histories, and
    about 5x faster again with Numba installed (the ``fast`` extra: the same count as compiled
    loops, the same bits). The rows may be float32 (counted in float64). A row the one-row function
    treats apart (non-finite, constant, one or two half cycles, a residue fatpack cannot close) goes
    through it."""
    import fatpack

    y = np.asarray(histories)
    if y.ndim != 2:
        raise ValueError(f"damage_equivalent_loads: histories must have shape (n, T), got {y.shape}")
    out = np.full(len(y), np.nan)
    power, cycles, stack, top, fast = _counted(y, m, n_eq, out)
    if not len(fast):
        return out
    closed, keep = [], []
    for i in fast:
        res = stack[i, :top[i]]
        try:
            closed.append(fatpack.concatenate_reversals(res, res))
            keep.append(i)
        except (ValueError, IndexError):
            out[i] = damage_equivalent_load(y[i], m, n_eq)
    if keep:
        power2, cycles2, _, _ = _power_sums(*_padded(closed), m)
        idx = np.asarray(keep)
        total, count = power[idx] + power2, cycles[idx] + cycles2
        out[idx] = (total / n_eq) ** (1.0 / m)
        none = count == 0  # fatpack finds no cycle: the one-row function says what that is
        for i in idx[none]:
            out[i] = damage_equivalent_load(y[i], m, n_eq)
    return out


def chunk_dels(shaft, tower, m_shaft, m_tower, n_eq):
    """DELs of the shaft torque and the tower-base moment of one chunk (worker entry point)."""
    return damage_equivalent_loads(shaft, m_shaft, n_eq), damage_equivalent_loads(tower, m_tower, n_eq)


# --------------------------------------------------------------------------------------------
# pCrunch's conventions
# --------------------------------------------------------------------------------------------
def _check_m(m, what="m"):
    if not (isinstance(m, (int, float, np.floating, np.integer)) and math.isfinite(m) and m > 0):
        raise ValueError(f"{what} (Woehler exponent) must be a finite number > 0, got {m!r}")
    return float(m)


def rainflow_counts(series, bins: int = 100, ultimate_load: Optional[float] = None):
    """``(counts, ranges)`` of a load history as pCrunch counts them (``FatigueParams.
    get_rainflow_counts``): fatpack's rainflow ranges and means (``k=256``), Goodman-corrected when
    ``ultimate_load`` is given, then counted in ``bins`` equal bins (halved until fatpack accepts them),
    each at its midpoint. A history without a cycle gives one zero range."""
    import fatpack

    y = np.asarray(series, dtype=np.float64)
    if y.ndim != 1 or not np.all(np.isfinite(y)):
        raise ValueError("rainflow_counts: the series must be a 1-D array of finite values")
    if not isinstance(bins, (int, np.integer)) or bins < 1:
        raise ValueError(f"rainflow_counts: bins must be an integer >= 1, got {bins!r}")
    try:
        ranges, means = fatpack.find_rainflow_ranges(y, k=256, return_means=True)
    except Exception:  # fatpack raises on a history with too few reversals; pCrunch counts nothing
        ranges = means = np.zeros(1)
    if ultimate_load is not None:
        su = float(ultimate_load)
        if not (math.isfinite(su) and su > 0):
            raise ValueError(f"ultimate_load must be a finite number > 0 (same unit as the load), got {ultimate_load!r}")
        if np.any(means >= su):
            raise ValueError(f"ultimate_load {su:g} is not above the largest cycle mean {means.max():g}: "
                             "the Goodman correction S/(1 - S_mean/S_ult) needs S_mean < S_ult")
        ranges = fatpack.find_goodman_equivalent_stress(ranges, means, su)
    b = int(bins)
    while True:
        try:
            return fatpack.find_range_count(ranges, b)
        except ValueError:
            b //= 2
            if b < 1:
                raise ValueError("rainflow_counts: fatpack found no bins for the ranges") from None


def del_binned(series, m: float, n_eq: float, bins: int = 100, ultimate_load: Optional[float] = None) -> float:
    """pCrunch's DEL (``FatigueParams.compute_del``): ``(sum_j n_j*S_j**m / n_eq)**(1/m)`` over the
    binned rainflow counts (``rainflow_counts``); pass the record's elapsed time (s) as ``n_eq`` for
    pCrunch's 1 Hz DEL. NaN for a history with a NaN."""
    m = _check_m(m)
    if not (math.isfinite(n_eq) and n_eq > 0):
        raise ValueError(f"n_eq (equivalent cycles) must be a finite number > 0, got {n_eq!r}")
    y = np.asarray(series, dtype=np.float64)
    if np.any(np.isnan(y)):
        return float("nan")
    counts, ranges = rainflow_counts(y, bins, ultimate_load)
    return float(np.sum(counts * ranges**m / n_eq) ** (1.0 / m))


class FatigueChannel(NamedTuple):
    """How a channel's DEL is counted: Woehler exponent ``m``, ``ultimate_load`` for the Goodman
    correction (``None``: none; same unit as the channel) and the number of range ``bins``."""

    m: float
    ultimate_load: Optional[float] = None
    bins: int = 100


#: jaxwind's fatigue channels and their Woehler exponents (the studies' defaults, steel: 4 [choice]).
DEFAULT_FATIGUE = {"shaft_torque": FatigueChannel(4.0), "tower_base_moment": FatigueChannel(4.0),
                   "gen_torque": FatigueChannel(4.0)}


def _time_and_columns(frame, time_column):
    import pandas as pd

    if not isinstance(frame, pd.DataFrame):
        raise TypeError(f"expected a pandas DataFrame of channels, got {type(frame).__name__}")
    if time_column not in frame.columns:
        raise ValueError(f"the frame has no time column {time_column!r}; columns: {list(frame.columns)}")
    t = np.asarray(frame[time_column], dtype=float)
    if t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError(f"column {time_column} must hold at least 2 finite, increasing times (s)")
    return t, [c for c in frame.columns if c != time_column]


def channel_statistics(frame, channels=None, time_column: str = "time_s"):
    """Per-channel statistics as pCrunch's ``AeroelasticOutput.summary_stats``: ``min``, ``max``,
    ``mean``, ``std`` (population, ``ddof=0``), ``median``, ``abs_max`` (pCrunch's ``abs``) and
    ``integrated`` (trapezoid over time, unit times s). One row per channel; ``frame`` is a trajectory
    (``SimResult.trajectory``) or an OpenFAST output (``openfast.read_openfast_out``)."""
    import pandas as pd

    t, cols = _time_and_columns(frame, time_column)
    if channels is not None:
        missing = sorted(set(channels) - set(cols))
        if missing:
            raise ValueError(f"channel(s) {missing} not in the frame; channels: {cols}")
        cols = [c for c in cols if c in set(channels)]
    rows = []
    for c in cols:
        x = np.asarray(frame[c], dtype=float)
        rows.append({"channel": c, "min": x.min(), "max": x.max(), "mean": x.mean(), "std": x.std(),
                     "median": np.median(x), "abs_max": np.abs(x).max(),
                     "integrated": float(np.sum(0.5 * (x[1:] + x[:-1]) * np.diff(t)))})
    return pd.DataFrame(rows).set_index("channel")


def fatigue_table(frame, fatigue: Optional[Dict[str, FatigueChannel]] = None, time_column: str = "time_s", *,
                  lifetime_years: float = 20.0, n_eq_life: float = 1e7):
    """DELs of a record per fatigue channel (``{channel: FatigueChannel}``, default ``DEFAULT_FATIGUE``
    for the channels present): ``del_1hz`` (pCrunch's binned DEL at ``N_eq`` = elapsed time), and
    ``del_life``, the record taken as the whole ``lifetime_years`` at ``n_eq_life`` equivalent cycles
    (``lifetime_del``). Columns ``channel, m, ultimate_load, bins, elapsed_s, del_1hz, n_eq_life,
    del_life``."""
    import pandas as pd

    t, cols = _time_and_columns(frame, time_column)
    if fatigue is None:
        fatigue = {k: v for k, v in DEFAULT_FATIGUE.items() if k in cols}
        if not fatigue:
            raise ValueError(f"no fatigue channel given and none of {sorted(DEFAULT_FATIGUE)} in the frame; "
                             "pass fatigue={channel: FatigueChannel(m)}")
    elapsed = float(t[-1] - t[0])
    rows = []
    for c, spec in fatigue.items():
        spec = FatigueChannel(*spec) if isinstance(spec, tuple) else FatigueChannel(spec)
        if c not in cols:
            raise ValueError(f"fatigue channel {c!r} is not in the frame; channels: {cols}")
        m = _check_m(spec.m, f"fatigue channel {c}: m")
        d = del_binned(frame[c], m, elapsed, spec.bins, spec.ultimate_load)
        rows.append({"channel": c, "m": m, "ultimate_load": spec.ultimate_load, "bins": spec.bins,
                     "elapsed_s": elapsed, "del_1hz": d, "n_eq_life": n_eq_life,
                     "del_life": lifetime_del([d], [1.0], m, lifetime_years=lifetime_years, n_eq_life=n_eq_life)})
    return pd.DataFrame(rows)


def lifetime_del(dels, weights, m: float, *, n_eq_rate_hz=1.0, lifetime_years: float = 20.0,
                 n_eq_life: Optional[float] = None, availability: float = 1.0, normalize: bool = False) -> float:
    """The lifetime DEL from per-bin short-term DELs (the IEC 61400-1 DLC 1.2 aggregation):

        DEL_life = ( (T_life/N_life) * availability * sum_i w_i * DEL_i**m * f_i )**(1/m)

    ``dels`` DEL_i of each wind-speed bin (load unit), ``weights`` w_i the fraction of the lifetime in
    each bin (``weibull_bin_weights``; they need not sum to 1: the rest of the lifetime adds no damage;
    ``normalize=True`` rescales them to 1 as pCrunch does), ``m`` the Woehler exponent, ``n_eq_rate_hz``
    f_i the equivalent-cycle rate of the short-term DELs (``n_eq/T``, 1 Hz for jaxwind's and pCrunch's;
    scalar or per bin), ``T_life = lifetime_years * 365 d``, ``n_eq_life`` N_life (default
    ``T_life * 1 Hz``, so 1 Hz DELs give ``(sum_i w_i*DEL_i**m)**(1/m)``)."""
    m = _check_m(m)
    d = np.asarray(dels, dtype=float).ravel()
    w = np.asarray(weights, dtype=float).ravel()
    f = np.broadcast_to(np.asarray(n_eq_rate_hz, dtype=float), d.shape) if d.size else np.zeros(0)
    if d.size == 0 or d.shape != w.shape:
        raise ValueError(f"lifetime_del: dels and weights must be non-empty and of one length, got {d.size} and {w.size}")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        bad = np.nonzero(~(np.isfinite(d) & (d >= 0)))[0]
        raise ValueError(f"lifetime_del: DELs must be finite and >= 0 (a flagged run has none), bins {bad.tolist()} are not")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError("lifetime_del: weights must be finite, >= 0 and not all 0")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError(f"lifetime_del: n_eq_rate_hz must be finite and > 0 Hz, got {n_eq_rate_hz!r}")
    if not (math.isfinite(lifetime_years) and lifetime_years > 0):
        raise ValueError(f"lifetime_years must be a finite number > 0, got {lifetime_years!r}")
    if not (math.isfinite(availability) and 0 < availability <= 1):
        raise ValueError(f"availability must lie in (0, 1], got {availability!r}")
    if normalize:
        w = w / w.sum()
    t_life = lifetime_years * SECONDS_PER_YEAR
    n_life = t_life if n_eq_life is None else float(n_eq_life)
    if not (math.isfinite(n_life) and n_life > 0):
        raise ValueError(f"n_eq_life must be a finite number > 0, got {n_eq_life!r}")
    return float((t_life / n_life * availability * np.sum(w * d**m * f)) ** (1.0 / m))


def annual_energy_kwh(mean_power_w, weights, availability: float = 1.0, hours_per_year: float = HOURS_PER_YEAR) -> float:
    """Annual energy (kWh) from the mean electrical power of each wind-speed bin (W) and the bins'
    probability masses (``weibull_bin_weights``): ``hours_per_year * availability * sum_i w_i*P_i``
    (IEC 61400-12-1's AEP with each bin at its simulated mean power; 8760 h)."""
    p = np.asarray(mean_power_w, dtype=float).ravel()
    w = np.asarray(weights, dtype=float).ravel()
    if p.size == 0 or p.shape != w.shape:
        raise ValueError(f"annual_energy_kwh: mean_power_w and weights must be non-empty and of one length, "
                         f"got {p.size} and {w.size}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"annual_energy_kwh: mean power must be finite (W), bins {np.nonzero(~np.isfinite(p))[0].tolist()} are not")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() > 1 + 1e-9:
        raise ValueError("annual_energy_kwh: weights must be probabilities: finite, >= 0 and summing to at most 1")
    if not (math.isfinite(availability) and 0 < availability <= 1):
        raise ValueError(f"availability must lie in (0, 1], got {availability!r}")
    return float(hours_per_year * availability * np.sum(w * p) / 1e3)


def weibull_bin_weights(bins_m_s, mean_speed: Optional[float] = None, *, k: float = 2.0,
                        scale: Optional[float] = None, iec_class: Optional[str] = None,
                        edges: bool = False) -> np.ndarray:
    """Probability mass of each wind-speed bin under a Weibull distribution
    ``F(V) = 1 - exp(-(V/A)**k)``: ``F(upper edge) - F(lower edge)``.

    ``bins_m_s``: bin centres (m/s; the edges are then the midpoints between them and half a spacing
    beyond the first and last), or with ``edges=True`` the ``n + 1`` bin edges. The distribution is given
    by exactly one of ``mean_speed`` (m/s, with shape ``k``: ``A = mean/Gamma(1 + 1/k)``), ``scale`` A
    (m/s, with ``k``), or ``iec_class`` (``"I"``, ``"II"``, ``"III"``): the Rayleigh distribution (k = 2)
    of the class's annual mean at hub height ``Vave = 0.2*Vref`` (IEC 61400-1 ed. 3, 6.3.1.1 and
    eq. (8)), e.g. 10 m/s for class I. The masses do not sum to 1: the wind outside the bins is left out.
    """
    b = np.asarray(bins_m_s, dtype=float).ravel()
    if not np.all(np.isfinite(b)) or np.any(np.diff(b) <= 0) or np.any(b < 0):
        raise ValueError("weibull_bin_weights: bins_m_s must be finite, >= 0 and strictly increasing (m/s)")
    if edges:
        if b.size < 2:
            raise ValueError("weibull_bin_weights: edges=True needs at least 2 edges")
        e = b
    else:
        if b.size < 2:
            raise ValueError("weibull_bin_weights: at least 2 bin centres are needed to place the edges "
                             "(or give the edges with edges=True)")
        mid = 0.5 * (b[1:] + b[:-1])
        e = np.concatenate([[max(0.0, b[0] - (mid[0] - b[0]))], mid, [b[-1] + (b[-1] - mid[-1])]])
    given = [name for name, v in (("mean_speed", mean_speed), ("scale", scale), ("iec_class", iec_class)) if v is not None]
    if len(given) != 1:
        raise ValueError(f"weibull_bin_weights: give exactly one of mean_speed, scale, iec_class, got {given or 'none'}")
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"weibull_bin_weights: shape k must be a finite number > 0, got {k!r}")
    if iec_class is not None:
        key = {1: "I", 2: "II", 3: "III"}.get(iec_class, str(iec_class).upper())
        if key not in IEC_CLASS_VREF:
            raise ValueError(f"weibull_bin_weights: iec_class must be one of 'I', 'II', 'III', got {iec_class!r}")
        if k != 2.0:
            raise ValueError("weibull_bin_weights: an IEC class gives the Rayleigh distribution (k = 2), got k = "
                             f"{k:g}; pass mean_speed=... for another shape")
        mean_speed = 0.2 * IEC_CLASS_VREF[key]
    if mean_speed is not None:
        if not (math.isfinite(mean_speed) and mean_speed > 0):
            raise ValueError(f"weibull_bin_weights: mean_speed must be a finite number > 0 m/s, got {mean_speed!r}")
        a = mean_speed / math.gamma(1.0 + 1.0 / k)
    else:
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"weibull_bin_weights: scale must be a finite number > 0 m/s, got {scale!r}")
        a = float(scale)
    cdf = 1.0 - np.exp(-((e / a) ** k))
    return np.diff(cdf)
