"""Sobol indices that say how sure they are: an extendable Saltelli design, bootstrap intervals,
warnings, and convergence against the base sample size.

- ``SobolDesign``: the Saltelli (2002, 2010) cross design on a scrambled Sobol sequence
  (``scipy.stats.qmc.Sobol``, fixed seed). Rows come in one block per base sample,
  ``A, AB_1 .. AB_d, [BA_1 .. BA_d,] B`` (SALib's layout), so the design at N is the first rows of
  the design at any larger N: ``extend`` returns only the new rows, and a finished run grows
  without re-simulating anything.
- ``indices``: first-order (Saltelli et al. 2010), total (Jansen 1999) and, optionally, second-order
  (Saltelli 2002) indices of every output column, each with a seeded percentile-bootstrap interval
  over base samples (Efron & Tibshirani 1993), the count of non-finite outputs, and ``warnings``.
- ``convergence`` / ``plot_convergence``: the indices and intervals on prefixes of the design.

The point estimates equal SALib's ``sobol.analyze`` on the same outputs (to float rounding); the
intervals are percentile intervals of our own (SALib gives normal-approximation half-widths only).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import warnings
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import pandas as pd

from . import _io

__all__ = ["SobolDesign", "SobolResult", "SobolWarning", "extend", "indices", "convergence",
           "plot_convergence", "format_warnings", "NONFINITE"]

_BITS = 30                 # scipy's default digit count: points are k / 2**30
_MAX_BASE = 2 ** _BITS     # the most points a 30-bit Sobol sequence has
_MAX_DIM = 21201 // 2      # scipy's direction numbers cover 21201 dimensions; the design needs 2 d
NONFINITE = ("raise", "max", "min", "drop")


class SobolWarning(UserWarning):
    """A Sobol design or estimate that is valid but weaker than it should be."""


def _is_pow2(n: int) -> bool:
    return n > 0 and (n & (n - 1)) == 0


# --------------------------------------------------------------------------------------------
# Design
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _base_sequence(dim: int, n: int, seed: int) -> np.ndarray:
    """The first ``n`` points of the scrambled (LMS + digital shift) Sobol sequence in ``dim``
    dimensions (Sobol 1967; Owen 1998), moved to the centres of their 2**-30 cells so that no
    coordinate is 0 (an inverse CDF at 0 is -inf). Read-only; cached."""
    try:
        from scipy.stats import qmc
    except ImportError:  # pragma: no cover
        raise ValueError("Sobol designs need scipy: pip install 'jaxwind[sensitivity]'") from None
    rng = np.random.default_rng(seed)
    try:
        engine = qmc.Sobol(d=dim, scramble=True, bits=_BITS, rng=rng)
    except TypeError:  # scipy < 1.15 names the generator `seed`
        engine = qmc.Sobol(d=dim, scramble=True, bits=_BITS, seed=rng)
    with warnings.catch_warnings():  # the power-of-2 advice is ours to give (SobolDesign)
        warnings.simplefilter("ignore", UserWarning)
        u = engine.random(n)
    u = u + 2.0 ** -(_BITS + 1)  # exact in float64
    u.setflags(write=False)
    return u


@dataclasses.dataclass(frozen=True)
class SobolDesign:
    """Saltelli's cross design for ``len(names)`` inputs on ``base_samples`` base rows of a scrambled
    Sobol sequence (Saltelli 2002; Saltelli et al. 2010), ``base_samples * block`` model runs.

    ``bounds``: optional ``(low, high)`` per input for ``points`` (default: the unit cube). A base
    size that is not a power of 2 loses the sequence's balance properties and warns."""

    names: Tuple[str, ...]
    base_samples: int
    second_order: bool = False
    seed: int = 0
    bounds: Optional[Tuple[Tuple[float, float], ...]] = None

    def __post_init__(self):
        names = tuple(self.names) if not isinstance(self.names, str) else (self.names,)
        if not names or not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            raise ValueError(f"SobolDesign: names must be distinct non-empty strings, got {self.names!r}")
        if len(names) > _MAX_DIM:
            raise ValueError(f"SobolDesign: names must hold at most {_MAX_DIM} inputs, got {len(names)}")
        object.__setattr__(self, "names", names)
        n = self.base_samples
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 2 <= n <= _MAX_BASE:
            raise ValueError(f"SobolDesign: base_samples must be an integer in [2, 2**{_BITS}], got {n!r}")
        object.__setattr__(self, "base_samples", int(n))
        if not isinstance(self.second_order, (bool, np.bool_)):
            raise ValueError(f"SobolDesign: second_order must be True or False, got {self.second_order!r}")
        object.__setattr__(self, "second_order", bool(self.second_order))
        if self.second_order and len(names) < 2:
            raise ValueError("SobolDesign: second_order needs at least 2 inputs, got 1")
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ValueError(f"SobolDesign: seed must be an integer >= 0, got {s!r}")
        object.__setattr__(self, "seed", int(s))
        if self.bounds is not None:
            b = np.asarray(self.bounds, dtype=float)
            if b.shape != (len(names), 2) or not np.all(np.isfinite(b)) or not np.all(b[:, 0] < b[:, 1]):
                raise ValueError(f"SobolDesign: bounds must be one finite (low, high) pair with low < high "
                                 f"per input ({len(names)}), got {self.bounds!r}")
            object.__setattr__(self, "bounds", tuple((float(lo), float(hi)) for lo, hi in b))
        if not _is_pow2(self.base_samples):
            warnings.warn(f"SobolDesign: base_samples = {self.base_samples} is not a power of 2; the Sobol "
                          f"sequence's balance properties need 2**k (e.g. {1 << self.base_samples.bit_length()})",
                          SobolWarning, stacklevel=3)

    # ---- sizes ---------------------------------------------------------------------------
    @property
    def d(self) -> int:
        """Number of inputs."""
        return len(self.names)

    @property
    def block(self) -> int:
        """Model runs per base sample: ``d + 2`` (``2 d + 2`` with second order)."""
        return (2 if self.second_order else 1) * self.d + 2

    @property
    def n_points(self) -> int:
        """Model runs in the whole design: ``base_samples * block``."""
        return self.base_samples * self.block

    def with_base(self, base_samples: int) -> "SobolDesign":
        """The same design at another base size (a prefix of, or an extension of, this one)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SobolWarning)
            return dataclasses.replace(self, base_samples=base_samples)

    # ---- points --------------------------------------------------------------------------
    def _rows(self, start, stop):
        n = self.n_points
        start = 0 if start is None else int(start)
        stop = n if stop is None else int(stop)
        if not 0 <= start <= stop <= n:
            raise ValueError(f"SobolDesign: rows need 0 <= start <= stop <= n_points = {n}, got {start}, {stop}")
        return start, stop

    def matrix(self, start: int = 0, stop: Optional[int] = None) -> np.ndarray:
        """Rows ``start:stop`` of the design in the open unit cube, ``(rows, d)``: per base sample
        ``A``, ``AB_i`` (A with column i from B), [``BA_i`` (B with column i from A),] ``B``."""
        start, stop = self._rows(start, stop)
        b0, b1 = start // self.block, -(-stop // self.block)
        base = _base_sequence(2 * self.d, b1, self.seed)[b0:b1]
        d = self.d
        a, b = base[:, :d], base[:, d:]
        m = np.empty((b1 - b0, self.block, d))
        m[:, 0] = a
        m[:, -1] = b
        for i in range(d):
            m[:, 1 + i] = a
            m[:, 1 + i, i] = b[:, i]
            if self.second_order:
                m[:, 1 + d + i] = b
                m[:, 1 + d + i, i] = a[:, i]
        m = m.reshape(-1, d)
        off = b0 * self.block
        return m[start - off:stop - off]

    def points(self, start: int = 0, stop: Optional[int] = None,
               ppf: Union[None, Mapping[str, Callable], Sequence[Callable]] = None) -> np.ndarray:
        """``matrix(start, stop)`` mapped to the inputs: column ``name`` through ``ppf[name]`` (an
        inverse CDF of a 1-D array in (0, 1)) where given, else affinely onto ``bounds`` where set,
        else left in the unit cube."""
        u = self.matrix(start, stop)
        x = u.copy()
        if self.bounds is not None:
            b = np.asarray(self.bounds)
            x = b[:, 0] + (b[:, 1] - b[:, 0]) * u
        if ppf is not None:
            if not isinstance(ppf, Mapping):
                ppf = list(ppf)
                if len(ppf) != self.d:
                    raise ValueError(f"SobolDesign.points: ppf must hold one callable per input ({self.d}), "
                                     f"got {len(ppf)}")
                ppf = dict(zip(self.names, ppf))
            unknown = set(ppf) - set(self.names)
            if unknown:
                raise ValueError(f"SobolDesign.points: ppf names {sorted(unknown)} are not inputs {list(self.names)}")
            for j, name in enumerate(self.names):
                if ppf.get(name) is not None:
                    x[:, j] = np.asarray(ppf[name](u[:, j]), dtype=float)
        return x

    # ---- persistence ---------------------------------------------------------------------
    def checksum(self) -> str:
        """SHA-256 (16 hex digits) of the base sequence: equal only where this scipy draws the
        same points, so a stored run is extended only on the sequence it was run on."""
        base = np.ascontiguousarray(_base_sequence(2 * self.d, self.base_samples, self.seed), dtype="<f8")
        return hashlib.sha256(base.tobytes()).hexdigest()[:16]

    def to_dict(self) -> dict:
        """The state that reproduces (and extends) this design: JSON-ready."""
        import scipy

        return {"method": "saltelli-sobol", "layout": "A, AB_1..AB_d, [BA_1..BA_d,] B per base sample",
                "names": list(self.names), "base_samples": self.base_samples,
                "second_order": self.second_order, "seed": self.seed,
                "bounds": None if self.bounds is None else [list(b) for b in self.bounds],
                "scipy": scipy.__version__, "checksum": self.checksum()}

    @classmethod
    def from_dict(cls, doc: Mapping, verify: bool = True) -> "SobolDesign":
        """Inverse of ``to_dict``; with ``verify``, refuse a design whose points this scipy does not
        reproduce (a changed Sobol generator would make an extension silently wrong)."""
        missing = {"names", "base_samples"} - set(doc)
        if missing:
            raise ValueError(f"SobolDesign.from_dict: doc lacks {sorted(missing)}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SobolWarning)
            design = cls(names=tuple(doc["names"]), base_samples=int(doc["base_samples"]),
                         second_order=bool(doc.get("second_order", False)), seed=int(doc.get("seed", 0)),
                         bounds=None if doc.get("bounds") is None else tuple(map(tuple, doc["bounds"])))
        if verify and doc.get("checksum") is not None and doc["checksum"] != design.checksum():
            import scipy

            raise ValueError(f"SobolDesign.from_dict: checksum {doc['checksum']} (scipy {doc.get('scipy', '?')}) "
                             f"differs from {design.checksum()} drawn by scipy {scipy.__version__}; "
                             f"the stored run cannot be extended on this installation")
        return design


def extend(design: SobolDesign, new_base_samples: int,
           ppf: Union[None, Mapping[str, Callable], Sequence[Callable]] = None) -> Tuple[SobolDesign, np.ndarray]:
    """``(design at new_base_samples, its rows not in design)``, the rows as ``SobolDesign.points``
    gives them. Outputs of the old rows followed by those of the new ones are the outputs of a fresh
    run at ``new_base_samples`` (same seed), row for row."""
    if isinstance(new_base_samples, bool) or not isinstance(new_base_samples, (int, np.integer)) \
            or not design.base_samples < new_base_samples <= _MAX_BASE:
        raise ValueError(f"extend: new_base_samples must be an integer in ({design.base_samples}, 2**{_BITS}], "
                         f"got {new_base_samples!r}")
    new = dataclasses.replace(design, base_samples=int(new_base_samples))
    return new, new.points(start=design.n_points, ppf=ppf)


# --------------------------------------------------------------------------------------------
# Estimates
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SobolResult:
    """Indices ``(outputs, inputs)`` with percentile-bootstrap intervals at level ``conf``; ``S2*``
    are ``(outputs, inputs, inputs)`` with values above the diagonal only (None without second
    order); ``*_half`` = ``(high - low) / 2``. ``nonfinite``: rows per output that were not finite; ``dropped``: base samples per
    output left out (``nonfinite='drop'``); ``warnings``: what to distrust."""

    names: Tuple[str, ...]
    outputs: Tuple[str, ...]
    base_samples: int
    conf: float
    n_boot: int
    S1: np.ndarray
    S1_low: np.ndarray
    S1_high: np.ndarray
    ST: np.ndarray
    ST_low: np.ndarray
    ST_high: np.ndarray
    S2: Optional[np.ndarray] = None
    S2_low: Optional[np.ndarray] = None
    S2_high: Optional[np.ndarray] = None
    nonfinite: Dict[str, int] = dataclasses.field(default_factory=dict)
    dropped: Dict[str, int] = dataclasses.field(default_factory=dict)
    warnings: List[str] = dataclasses.field(default_factory=list)

    @property
    def S1_half(self) -> np.ndarray:
        return 0.5 * (self.S1_high - self.S1_low)

    @property
    def ST_half(self) -> np.ndarray:
        return 0.5 * (self.ST_high - self.ST_low)

    @property
    def S2_half(self) -> Optional[np.ndarray]:
        return None if self.S2 is None else 0.5 * (self.S2_high - self.S2_low)

    def table(self, second_order: bool = True) -> pd.DataFrame:
        """One row per (output, input): ``output, input, S1, S1_low, S1_high, ST, ST_low, ST_high,
        S1_half, ST_half``; with second-order indices (and ``second_order``) also one row per
        (output, pair) named ``"xi:xj"`` in ``input``, with ``S2, S2_low, S2_high, S2_half``."""
        k, d = self.S1.shape
        first = pd.DataFrame({
            "output": np.repeat(self.outputs, d), "input": np.tile(self.names, k),
            "S1": self.S1.ravel(), "S1_low": self.S1_low.ravel(), "S1_high": self.S1_high.ravel(),
            "ST": self.ST.ravel(), "ST_low": self.ST_low.ravel(), "ST_high": self.ST_high.ravel(),
            "S1_half": self.S1_half.ravel(), "ST_half": self.ST_half.ravel()})
        if self.S2 is None or not second_order:
            return first
        iu, ju = np.triu_indices(d, 1)
        pairs = [f"{self.names[i]}:{self.names[j]}" for i, j in zip(iu, ju)]
        second = pd.DataFrame({
            "output": np.repeat(self.outputs, len(pairs)), "input": np.tile(pairs, k),
            "S2": self.S2[:, iu, ju].ravel(), "S2_low": self.S2_low[:, iu, ju].ravel(),
            "S2_high": self.S2_high[:, iu, ju].ravel(), "S2_half": self.S2_half[:, iu, ju].ravel()})
        return pd.concat([first, second], ignore_index=True)


def _as_outputs(design: SobolDesign, Y, outputs) -> Tuple[np.ndarray, Tuple[str, ...]]:
    if isinstance(Y, pd.Series):
        Y = Y.to_frame()
    if isinstance(Y, pd.DataFrame):
        names = tuple(map(str, Y.columns))
        y = Y.to_numpy(dtype=float)
    else:
        y = np.asarray(Y, dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        names = tuple(f"y{j}" for j in range(y.shape[1])) if y.ndim == 2 else ()
    if y.ndim != 2 or y.shape[0] != design.n_points or y.shape[1] < 1:
        raise ValueError(f"indices: Y must have design.n_points = {design.n_points} rows ({design.base_samples} "
                         f"base samples x {design.block} runs) and >= 1 output column, got shape {np.shape(Y)}")
    if outputs is not None:
        names = (outputs,) if isinstance(outputs, str) else tuple(map(str, outputs))
        if len(names) != y.shape[1]:
            raise ValueError(f"indices: outputs must name the {y.shape[1]} columns of Y, got {len(names)}")
    return y, names


FIRST_ORDER = ("saltelli", "janon")


def _row_terms(z: np.ndarray, d: int, second_order: bool, first_order: str = "saltelli") -> np.ndarray:
    """Per base sample, the terms whose means give every estimate: ``A, B, A^2, B^2``, Saltelli
    2010's ``B (AB_i - A)``, Jansen 1999's ``(A - AB_i)^2 / 2``, Saltelli 2002's
    ``BA_i AB_j - A B`` (i < j) and, for ``first_order="janon"``, ``B AB_i, AB_i, AB_i^2`` (``B`` and
    ``AB_i`` share input ``i`` only). ``z``: ``(N, block)`` standardised outputs."""
    a, b, ab = z[:, 0], z[:, -1], z[:, 1:d + 1]
    cols = [a[:, None], b[:, None], (a * a)[:, None], (b * b)[:, None],
            b[:, None] * (ab - a[:, None]), 0.5 * (a[:, None] - ab) ** 2]
    if second_order:
        ba = z[:, d + 1:2 * d + 1]
        iu, ju = np.triu_indices(d, 1)
        cols.append(ba[:, iu] * ab[:, ju] - (a * b)[:, None])
    if first_order == "janon":
        cols += [b[:, None] * ab, ab, ab * ab]
    return np.concatenate(cols, axis=1)


def _estimates(m: np.ndarray, d: int, second_order: bool, first_order: str = "saltelli"):
    """S1, ST [, S2] from the means ``m`` (``(..., q)``) of ``_row_terms``; the variance is that of
    ``A`` and ``B`` pooled (as SALib). ``first_order="janon"``: Janon et al. (2014)'s asymptotically
    efficient S1 from the pairs ``(B, AB_i)``, ``(E[B AB_i] - M^2) / ((E[B^2] + E[AB_i^2])/2 - M^2)``
    with ``M = (E[B] + E[AB_i])/2``: much tighter than Saltelli's where S1 is large."""
    mean = 0.5 * (m[..., 0] + m[..., 1])
    var = 0.5 * (m[..., 2] + m[..., 3]) - mean ** 2
    n_s2 = d * (d - 1) // 2 if second_order else 0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(var > 1e-12, 1.0 / var, np.nan)[..., None]
        s1 = m[..., 4:4 + d] * inv
        st = m[..., 4 + d:4 + 2 * d] * inv
        s1_saltelli = s1
        if first_order == "janon":
            j0 = 4 + 2 * d + n_s2
            bab, mab, ab2 = m[..., j0:j0 + d], m[..., j0 + d:j0 + 2 * d], m[..., j0 + 2 * d:j0 + 3 * d]
            mm = 0.5 * (m[..., 1:2] + mab)
            den = 0.5 * (m[..., 3:4] + ab2) - mm ** 2
            s1 = np.where(den > 1e-12, (bab - mm ** 2) / den, np.nan)
        if not second_order:
            return s1, st, None
        iu, ju = np.triu_indices(d, 1)
        s2 = np.full(m.shape[:-1] + (d, d), np.nan)
        s2[..., iu, ju] = m[..., 4 + 2 * d:4 + 2 * d + n_s2] * inv - s1_saltelli[..., iu] - s1_saltelli[..., ju]
    return s1, st, s2


def _boot_means(terms: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    """Means of ``terms`` (``(n, q)``) over ``n_boot`` resamples of its rows with replacement,
    ``(n_boot, q)``; resample counts times terms in chunks of about 2**22 counts. The resamples
    depend only on ``(seed, n, n_boot)``."""
    n = terms.shape[0]
    rng = np.random.default_rng([seed, n, 0x5B0B])
    chunk = max(1, (1 << 22) // n)
    out = np.empty((n_boot, terms.shape[1]))
    for s in range(0, n_boot, chunk):
        c = min(chunk, n_boot - s)
        r = rng.integers(0, n, size=(c, n))
        w = np.bincount((r + n * np.arange(c)[:, None]).ravel(), minlength=c * n).reshape(c, n)
        out[s:s + c] = (w @ terms) / n
    return out


def indices(design: SobolDesign, Y, *, outputs: Optional[Sequence[str]] = None, conf: float = 0.95,
            n_boot: int = 1000, seed: Optional[int] = None, nonfinite: str = "raise",
            max_half_width: float = 0.05, min_base: int = 64, first_order: str = "saltelli") -> SobolResult:
    """First-order (Saltelli et al. 2010, or Janon et al. 2014 with ``first_order="janon"``), total
    (Jansen 1999) and, with ``design.second_order``,
    second-order (Saltelli 2002) Sobol indices of each column of ``Y`` (the outputs of
    ``design.points()``, row for row; a DataFrame's columns name the outputs), each with a
    ``conf`` percentile-bootstrap interval over ``n_boot`` resamples of the base samples (Efron &
    Tibshirani 1993), seeded by ``seed`` (default ``design.seed``).

    Outputs are standardised by their mean and standard deviation first (as SALib). Non-finite
    outputs (diverged runs): ``nonfinite='raise'`` refuses them; ``'max'``/``'min'`` censor each to
    the largest/smallest finite value of its output (the worst, for a cost); ``'drop'`` leaves out
    the base samples that hold one (biased where divergence depends on the inputs). All but
    'raise' count them and warn. ``warnings`` also flags N < ``min_base``, a base size that is not
    a power of 2, half-widths above ``max_half_width``, indices outside [0, 1] by more than their
    half-width, and S1 above ST by more than both half-widths."""
    y, names = _as_outputs(design, Y, outputs)
    if first_order not in FIRST_ORDER:
        raise ValueError(f"indices: first_order must be one of {FIRST_ORDER}, got {first_order!r}")
    if nonfinite not in NONFINITE:
        raise ValueError(f"indices: nonfinite must be one of {NONFINITE}, got {nonfinite!r}")
    if not (isinstance(conf, (float, int)) and 0.5 <= conf < 1):
        raise ValueError(f"indices: conf must be in [0.5, 1), got {conf!r}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or not 20 <= n_boot <= 1_000_000:
        raise ValueError(f"indices: n_boot must be an integer in [20, 1000000], got {n_boot!r}")
    if not (isinstance(max_half_width, (float, int)) and 0 < max_half_width <= 1):
        raise ValueError(f"indices: max_half_width must be in (0, 1], got {max_half_width!r}")
    if isinstance(min_base, bool) or not isinstance(min_base, (int, np.integer)) or min_base < 2:
        raise ValueError(f"indices: min_base must be an integer >= 2, got {min_base!r}")
    seed = design.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"indices: seed must be an integer >= 0, got {seed!r}")

    N, block, d, so = design.base_samples, design.block, design.d, design.second_order
    notes: List[str] = []
    if N < min_base:
        notes.append(f"N = {N} base samples is below min_base = {min_base}: the indices and their "
                     f"intervals are not reliable")
    if not _is_pow2(N):
        notes.append(f"N = {N} is not a power of 2: the Sobol sequence's balance is lost")

    bad = ~np.isfinite(y)
    counts = {o: int(c) for o, c in zip(names, bad.sum(axis=0))}
    if bad.any() and nonfinite == "raise":
        listed = ", ".join(f"{o}: {c}" for o, c in counts.items() if c)
        raise ValueError(f"indices: Y holds non-finite outputs ({listed} of {design.n_points} rows); censor them "
                         f"first or pass nonfinite='max', 'min' or 'drop'")

    k = y.shape[1]
    shape = (k, d)
    est = {key: np.full(shape, np.nan) for key in ("S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high")}
    if so:
        est.update({key: np.full((k, d, d), np.nan) for key in ("S2", "S2_low", "S2_high")})
    dropped: Dict[str, int] = {}
    q = np.array([(1 - conf) / 2, (1 + conf) / 2]) * 100
    for j, o in enumerate(names):
        col = y[:, j].copy()
        keep = np.ones(N, bool)
        if counts[o]:
            blocks_bad = bad[:, j].reshape(N, block).any(axis=1)
            if nonfinite == "drop":
                keep = ~blocks_bad
                dropped[o] = int(blocks_bad.sum())
                how = (f"their {dropped[o]} base samples left out (nonfinite='drop'; biased where divergence "
                       f"depends on the inputs)")
            elif (~bad[:, j]).any():
                fill = np.nanmax(col[~bad[:, j]]) if nonfinite == "max" else np.nanmin(col[~bad[:, j]])
                col[bad[:, j]] = fill
                how = f"censored to the {'largest' if nonfinite == 'max' else 'smallest'} finite value {fill:.6g}"
            else:
                keep[:] = False
                how = "none finite"
            notes.append(f"{o}: {counts[o]} of {design.n_points} rows non-finite (in {int(blocks_bad.sum())} of "
                         f"{N} base samples), {how}")
        z = col.reshape(N, block)[keep]
        if len(z) < 2:
            notes.append(f"{o}: fewer than 2 usable base samples; indices undefined")
            continue
        mu, sd = z.mean(), z.std()
        if not sd > 1e-12 * max(1.0, abs(mu)):
            notes.append(f"{o}: constant output ({mu:.6g}); indices undefined")
            continue
        terms = _row_terms((z - mu) / sd, d, so, first_order)
        point = _estimates(terms.mean(axis=0), d, so, first_order)
        boot = _estimates(_boot_means(terms, n_boot, seed), d, so, first_order)
        undefined = int(np.isnan(boot[0][:, 0]).sum())
        if undefined:
            notes.append(f"{o}: {undefined} of {n_boot} bootstrap resamples had zero variance and were left out")
        for key, p, b in zip(("S1", "ST", "S2"), point, boot):
            if p is None:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # NaN below the S2 diagonal
                lo, hi = np.nanpercentile(b, q, axis=0)
            est[key][j], est[key + "_low"][j], est[key + "_high"][j] = p, lo, hi

    res = SobolResult(names=design.names, outputs=names, base_samples=N, conf=float(conf), n_boot=int(n_boot),
                      nonfinite=counts, dropped=dropped, warnings=notes, **est)
    notes.extend(_checks(res, max_half_width))
    return res


def _checks(res: SobolResult, max_half_width: float) -> List[str]:
    """Warnings on wide intervals, indices out of [0, 1] and S1 > ST, one line per output and kind."""
    out = []
    kinds = [("S1", res.S1, res.S1_half, list(res.names)), ("ST", res.ST, res.ST_half, list(res.names))]
    if res.S2 is not None:
        iu, ju = np.triu_indices(len(res.names), 1)
        pairs = [f"{res.names[i]}:{res.names[j]}" for i, j in zip(iu, ju)]
        kinds.append(("S2", res.S2[:, iu, ju], res.S2_half[:, iu, ju], pairs))
    for j, o in enumerate(res.outputs):
        for kind, s, h, labels in kinds:
            s, h = s[j], h[j]
            wide = [f"{lab} ({hw:.3f})" for lab, hw in zip(labels, h) if hw > max_half_width]
            if wide:
                out.append(f"{o}: {kind} half-width above {max_half_width:g} for {', '.join(wide)}")
            off = [f"{lab} = {v:.3f} ± {hw:.3f}" for lab, v, hw in zip(labels, s, h) if v < -hw or v > 1 + hw]
            if off:
                out.append(f"{o}: {kind} outside [0, 1] by more than its half-width: {', '.join(off)}")
        gap = res.S1[j] - res.ST[j] - res.S1_half[j] - res.ST_half[j]
        above = [f"{n} ({a:.3f} > {t:.3f})" for n, a, t, g in zip(res.names, res.S1[j], res.ST[j], gap) if g > 0]
        if above:
            out.append(f"{o}: S1 above ST by more than both half-widths for {', '.join(above)}")
    return out


def format_warnings(result: Union[SobolResult, Sequence[str]]) -> str:
    """The warnings as an indented list under a heading ('' when there are none)."""
    lines = list(result.warnings if isinstance(result, SobolResult) else result)
    if not lines:
        return ""
    head = f"Sobol indices (N = {result.base_samples}): {len(lines)} warning(s)" \
        if isinstance(result, SobolResult) else f"Sobol indices: {len(lines)} warning(s)"
    return "\n".join([head] + [f"  - {line}" for line in lines])


# --------------------------------------------------------------------------------------------
# Convergence
# --------------------------------------------------------------------------------------------
def convergence(design: SobolDesign, Y, sizes: Optional[Sequence[int]] = None, **kwargs) -> pd.DataFrame:
    """``SobolResult.table()`` at each base size in ``sizes`` (default: the powers of 2 from 16 up
    to, and including, ``design.base_samples``), each from the prefix of the design and of ``Y``
    that a run at that size would have; column ``N`` says which, ``warnings`` how many warnings it
    had. ``kwargs`` go to ``indices``."""
    N = design.base_samples
    if sizes is None:
        sizes = [1 << e for e in range(4, N.bit_length()) if (1 << e) < N] + [N]
    sizes = sorted({int(s) for s in sizes})
    if not sizes or sizes[0] < 2 or sizes[-1] > N:
        raise ValueError(f"convergence: sizes must be integers in [2, design.base_samples = {N}], got {sizes}")
    y = Y.to_numpy(dtype=float) if isinstance(Y, (pd.DataFrame, pd.Series)) else np.asarray(Y, dtype=float)
    if isinstance(Y, pd.Series):
        Y = Y.to_frame()
    if isinstance(Y, pd.DataFrame) and kwargs.get("outputs") is None:
        kwargs["outputs"] = tuple(map(str, Y.columns))
    frames = []
    for n in sizes:
        sub = design.with_base(n)
        r = indices(sub, y[:sub.n_points], **kwargs)
        t = r.table()
        t.insert(0, "N", n)
        t["warnings"] = len(r.warnings)
        frames.append(t)
    return pd.concat(frames, ignore_index=True)


def plot_convergence(table: pd.DataFrame, path, title: str = "") -> Path:
    """One panel per output: S1 (solid) and ST (dashed) of every input against the base sample
    size N (log 2 axis), with their bootstrap intervals shaded. Writes ``path`` (PNG) and returns it."""
    need = {"N", "output", "input", "S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"}
    if not need <= set(table.columns):
        raise ValueError(f"plot_convergence: table lacks columns {sorted(need - set(table.columns))} "
                         f"(pass the output of convergence)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = table[table["S1"].notna() | table["ST"].notna()]
    outputs = list(dict.fromkeys(t["output"]))
    if not outputs:
        raise ValueError("plot_convergence: table holds no first-order or total index")
    fig, axes = plt.subplots(1, len(outputs), figsize=(4.6 * len(outputs), 3.8), squeeze=False, sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, o in zip(axes[0], outputs):
        g = t[t["output"] == o]
        for c, name in zip(itertools.cycle(colors), dict.fromkeys(g["input"])):
            h = g[g["input"] == name].sort_values("N")
            for kind, ls in (("S1", "-"), ("ST", "--")):
                ax.plot(h["N"], h[kind], ls, color=c, marker=".", label=f"{kind} {name}")
                ax.fill_between(h["N"], h[f"{kind}_low"], h[f"{kind}_high"], color=c, alpha=0.12, lw=0)
        ax.set_xscale("log", base=2)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("base samples N")
        ax.set_title(str(o))
    axes[0, 0].set_ylabel("Sobol index (shaded: bootstrap interval)")
    axes[0, -1].legend(fontsize=6, ncol=2)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _io.save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
