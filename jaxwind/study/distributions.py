"""Distributions of a study's randomised inputs (a TOML value or a table with ``dist``).

``fixed`` (value), ``uniform``/``loguniform`` (low, high), ``normal`` (mean, std), ``weibull``
(shape k, scale A in the input's unit, optionally truncated to [low, high]), ``randint`` (low,
high, both included: for integer inputs such as a wind seed) and ``choice`` (values[, weights]).
Each maps uniforms in [0, 1) to samples by its inverse CDF, so that plain random, Latin
hypercube and Sobol sampling all go through one path.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Tuple

import numpy as np

_DIST_PARAMS = {
    "fixed": ("value",),
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "choice": ("values", "weights"),
    "weibull": ("shape", "scale", "low", "high"),
    "randint": ("low", "high"),
}
_OPTIONAL = {"weights", "low", "high"}  # optional fields (weibull's truncation, choice's weights)


@dataclasses.dataclass(frozen=True)
class Distribution:
    """One randomised input (see the module's docstring for the kinds and their fields)."""

    kind: str
    args: Tuple

    @property
    def is_random(self) -> bool:
        return self.kind != "fixed"

    def sample(self, u: np.ndarray) -> np.ndarray:
        """Map uniforms in [0, 1) to samples (inverse CDF)."""
        if self.kind == "fixed":
            return np.full(u.shape, self.args[0], dtype=object if isinstance(self.args[0], str) else float)
        if self.kind == "uniform":
            lo, hi = self.args
            return lo + u * (hi - lo)
        if self.kind == "loguniform":
            lo, hi = self.args
            return np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo)))
        if self.kind == "weibull":
            k, a, lo, hi = self.args
            f_lo, f_hi = (1.0 - math.exp(-(lo / a) ** k)), (1.0 - math.exp(-(hi / a) ** k))
            q = f_lo + u * (f_hi - f_lo)  # truncated to [low, high] by its CDF
            return a * (-np.log1p(-np.minimum(q, 1 - 1e-16))) ** (1.0 / k)
        if self.kind == "randint":
            lo, hi = self.args
            return np.minimum(lo + np.floor(u * (hi - lo + 1)), hi)
        if self.kind == "normal":
            from statistics import NormalDist

            mu, sd = self.args
            nd = NormalDist(mu, sd)
            return np.array([nd.inv_cdf(min(max(x, 1e-12), 1 - 1e-12)) for x in u])
        values, weights = self.args
        cdf = np.cumsum(weights) / np.sum(weights)
        idx = np.minimum(np.searchsorted(cdf, u, side="right"), len(values) - 1)
        out = np.empty(u.shape, dtype=object)
        out[:] = [values[i] for i in idx]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            return out.astype(float)
        return out


def parse_distribution(key: str, spec: Any, lo=None, hi=None, allowed_values=None) -> Distribution:
    """A TOML value (a plain number/string, or a table with ``dist``) -> ``Distribution``.

    ``lo``/``hi`` bound the support (inclusive); ``allowed_values`` restricts strings.
    """
    if not isinstance(spec, dict):
        spec = {"dist": "fixed", "value": spec}
    spec = dict(spec)
    kind = spec.pop("dist", None)
    if kind not in _DIST_PARAMS:
        raise ValueError(f"{key}: 'dist' must be one of {sorted(_DIST_PARAMS)}, got {kind!r}")
    names = _DIST_PARAMS[kind]
    unknown = set(spec) - set(names)
    if unknown:
        raise ValueError(f"{key}: unknown field(s) {sorted(unknown)} for dist={kind!r}; allowed: {list(names)}")
    required = [n for n in names if n not in _OPTIONAL or kind not in ("weibull", "choice")]
    missing = [n for n in required if n not in spec]
    if missing:
        raise ValueError(f"{key}: dist={kind!r} needs {missing}")

    def num(name, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{key}.{name} must be a finite number, got {v!r}")
        return float(v)

    def check_range(vals):
        for v in vals:
            if isinstance(v, str):
                if allowed_values is None:
                    raise ValueError(f"{key}: expected a number, got {v!r}")
                if v not in allowed_values:
                    raise ValueError(f"{key}: {v!r} is not one of {sorted(allowed_values)}")
                continue
            if allowed_values is not None and lo is None:
                raise ValueError(f"{key}: expected one of {sorted(allowed_values)}, got {v!r}")
            if lo is not None and v < lo or hi is not None and v > hi:
                raise ValueError(f"{key}: value {v} outside the allowed range [{lo}, {hi}]")

    if kind == "fixed":
        v = spec["value"]
        if not isinstance(v, str):
            v = num("value", v)
        check_range([v])
        return Distribution("fixed", (v,))
    if kind in ("uniform", "loguniform"):
        a, b = num("low", spec["low"]), num("high", spec["high"])
        if not a < b:
            raise ValueError(f"{key}: needs low < high, got low={a}, high={b}")
        if kind == "loguniform" and a <= 0:
            raise ValueError(f"{key}: loguniform needs low > 0, got {a}")
        check_range([a, b])
        return Distribution(kind, (a, b))
    if kind == "weibull":
        k, a = num("shape", spec["shape"]), num("scale", spec["scale"])
        if k <= 0 or a <= 0:
            raise ValueError(f"{key}: weibull needs shape > 0 and scale > 0, got shape={k}, scale={a}")
        w_lo = num("low", spec.get("low", 0.0 if lo is None else max(lo, 0.0)))
        w_hi = num("high", spec.get("high", a * 20.0 if hi is None else hi))
        if not 0 <= w_lo < w_hi:
            raise ValueError(f"{key}: weibull needs 0 <= low < high, got low={w_lo}, high={w_hi}")
        check_range([w_lo, w_hi])
        return Distribution("weibull", (k, a, w_lo, w_hi))
    if kind == "randint":
        ints = []
        for name in ("low", "high"):
            v = spec[name]
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{key}.{name} must be an integer, got {v!r}")
            ints.append(v)
        if not ints[0] <= ints[1]:
            raise ValueError(f"{key}: randint needs low <= high, got low={ints[0]}, high={ints[1]}")
        check_range(ints)
        return Distribution("randint", (float(ints[0]), float(ints[1])))
    if kind == "normal":
        mu, sd = num("mean", spec["mean"]), num("std", spec["std"])
        if sd <= 0:
            raise ValueError(f"{key}: normal needs std > 0, got {sd}")
        if lo is not None or hi is not None:
            # a normal input must stay well inside a bounded support
            if (lo is not None and mu - 6 * sd < lo) or (hi is not None and mu + 6 * sd > hi):
                raise ValueError(f"{key}: normal(mean={mu}, std={sd}) reaches outside the allowed "
                                 f"range [{lo}, {hi}] within 6 std; use uniform or a smaller std")
        return Distribution("normal", (mu, sd))
    values = spec["values"]
    if not isinstance(values, list) or not values:
        raise ValueError(f"{key}.values must be a non-empty list")
    values = [v if isinstance(v, str) else num("values", v) for v in values]
    check_range(values)
    weights = spec.get("weights", [1.0] * len(values))
    if not isinstance(weights, list) or len(weights) != len(values):
        raise ValueError(f"{key}.weights must be a list as long as values ({len(values)})")
    weights = [num("weights", w) for w in weights]
    if any(w < 0 for w in weights) or sum(weights) <= 0:
        raise ValueError(f"{key}.weights must be >= 0 with a positive sum")
    return Distribution("choice", (tuple(values), tuple(weights)))
