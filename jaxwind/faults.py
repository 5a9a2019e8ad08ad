"""Pitch-actuator faults as data (docs/MODEL.md section 2; paper eqs. (5)-(7), (40)).

A ``FaultSpec`` holds, for every turbine, up to K dynamic-change events (kind, window, ramps),
one bias window and one effectiveness window. Leaves have shape ``(n_turbines,)`` (bias,
effectiveness) and ``(n_turbines, K)`` (events), or broadcast against them, so one compiled
program runs a batch in which every turbine has its own faults.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np

#: Dynamic-change kinds and their integer codes.
FAULT_KINDS = {"none": 0, "PW": 1, "HL": 2, "HAC": 3}
FAULT_KIND_NAMES = {v: k for k, v in FAULT_KINDS.items()}
_KIND_ALIASES = {
    "none": 0, "normal": 0, "n": 0,
    "pw": 1, "pump-wear": 1, "pump_wear": 1,
    "hl": 2, "hydraulic-leak": 2, "hydraulic_leak": 2,
    "hac": 3, "high-air-content": 3, "high_air_content": 3,
}


class FaultSpec(NamedTuple):
    """Faults of a batch. Times in s, bias in deg, effectiveness in (0, 1].

    ``dc_*`` fields have a trailing event axis of length K (the same K for the whole batch).
    Events add where windows overlap; ramps are linear, 0 means a step.
    """

    dc_kind: np.ndarray  # int, 0 none / 1 PW / 2 HL / 3 HAC
    dc_start_s: np.ndarray
    dc_end_s: np.ndarray
    dc_ramp_in_s: np.ndarray
    dc_ramp_out_s: np.ndarray
    bias_deg: np.ndarray
    bias_start_s: np.ndarray
    bias_end_s: np.ndarray
    effectiveness: np.ndarray
    effectiveness_start_s: np.ndarray
    effectiveness_end_s: np.ndarray

    @property
    def n_events(self) -> int:
        return int(np.shape(self.dc_kind)[-1])


def kind_code(kind) -> int:
    """Integer code of a dynamic-change kind given as a name or a code."""
    if isinstance(kind, str):
        code = _KIND_ALIASES.get(kind.strip().lower())
        if code is None:
            raise ValueError(f"unknown fault kind {kind!r}; allowed: none, PW, HL, HAC")
        return code
    code = int(kind)
    if code not in FAULT_KIND_NAMES:
        raise ValueError(f"unknown fault kind code {kind!r}; allowed: 0 (none), 1 (PW), 2 (HL), 3 (HAC)")
    return code


def make_faults(events: Sequence[dict] = (), bias_deg=0.0, bias_window=(0.0, 0.0),
                effectiveness=1.0, effectiveness_window=(0.0, 0.0)) -> FaultSpec:
    """Faults of one turbine.

    ``events`` is a list of dicts ``{"kind": "PW", "start_s": 400, "end_s": 600,
    "ramp_in_s": 0, "ramp_out_s": 0}``. The bias and effectiveness act inside their windows.
    """
    events = list(events) or [{"kind": "none", "start_s": 0.0, "end_s": 0.0}]
    allowed = {"kind", "start_s", "end_s", "ramp_in_s", "ramp_out_s"}
    for ev in events:
        unknown = set(ev) - allowed
        if unknown:
            raise ValueError(f"unknown fault event field(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    spec = FaultSpec(
        dc_kind=np.array([kind_code(e.get("kind", "none")) for e in events], dtype=np.int32),
        dc_start_s=np.array([float(e.get("start_s", 0.0)) for e in events]),
        dc_end_s=np.array([float(e.get("end_s", 0.0)) for e in events]),
        dc_ramp_in_s=np.array([float(e.get("ramp_in_s", 0.0)) for e in events]),
        dc_ramp_out_s=np.array([float(e.get("ramp_out_s", 0.0)) for e in events]),
        bias_deg=np.array(float(bias_deg)),
        bias_start_s=np.array(float(bias_window[0])),
        bias_end_s=np.array(float(bias_window[1])),
        effectiveness=np.array(float(effectiveness)),
        effectiveness_start_s=np.array(float(effectiveness_window[0])),
        effectiveness_end_s=np.array(float(effectiveness_window[1])),
    )
    validate_faults(spec)
    return spec


def no_faults() -> FaultSpec:
    return make_faults()


#: The paper's scenarios (docs/MODEL.md section 2): bias 3 deg and effectiveness 0.6 are [choice].
PAPER_SCENARIOS = ("none", "dynamic-change", "bias-pw", "effectiveness-hl")


def paper_faults(scenario: str, bias_deg: float = 3.0, effectiveness: float = 0.6) -> FaultSpec:
    """Faults of a paper scenario: ``none``, ``dynamic-change`` (PW 400-600 s, HL 700-900 s,
    HAC 1000-1200 s, eq. (40)), ``bias-pw`` (bias with PW) or ``effectiveness-hl``."""
    if scenario in ("none", "normal"):
        return no_faults()
    if scenario == "dynamic-change":
        return make_faults([
            {"kind": "PW", "start_s": 400.0, "end_s": 600.0},
            {"kind": "HL", "start_s": 700.0, "end_s": 900.0},
            {"kind": "HAC", "start_s": 1000.0, "end_s": 1200.0},
        ])
    if scenario == "bias-pw":
        return make_faults([{"kind": "PW", "start_s": 400.0, "end_s": 600.0}],
                           bias_deg=bias_deg, bias_window=(400.0, 600.0))
    if scenario == "effectiveness-hl":
        return make_faults([{"kind": "HL", "start_s": 700.0, "end_s": 900.0}],
                           effectiveness=effectiveness, effectiveness_window=(700.0, 900.0))
    raise ValueError(f"unknown fault scenario {scenario!r}; allowed: {', '.join(PAPER_SCENARIOS)}")


def stack_faults(specs: Sequence[FaultSpec]) -> FaultSpec:
    """Stack single-turbine specs into a batch, padding event lists with 'none' events."""
    if not specs:
        raise ValueError("stack_faults needs at least one FaultSpec")
    k = max(s.n_events for s in specs)

    def pad(s):
        extra = k - s.n_events
        if extra == 0:
            return s
        z = np.zeros(extra)
        return s._replace(
            dc_kind=np.concatenate([s.dc_kind, np.zeros(extra, np.int32)]),
            dc_start_s=np.concatenate([s.dc_start_s, z]),
            dc_end_s=np.concatenate([s.dc_end_s, z]),
            dc_ramp_in_s=np.concatenate([s.dc_ramp_in_s, z]),
            dc_ramp_out_s=np.concatenate([s.dc_ramp_out_s, z]),
        )

    padded = [pad(s) for s in specs]
    return FaultSpec(*[np.stack([np.asarray(getattr(s, f)) for s in padded]) for f in FaultSpec._fields])


def validate_faults(spec: FaultSpec) -> None:
    """Raise ``ValueError`` naming the field if a fault value is out of its range."""
    kinds = np.asarray(spec.dc_kind)
    if not np.issubdtype(kinds.dtype, np.integer) or np.any((kinds < 0) | (kinds > 3)):
        raise ValueError(f"faults.dc_kind must be integer codes 0..3 (none, PW, HL, HAC), got {kinds}")
    for f in FaultSpec._fields:
        if f != "dc_kind" and not np.all(np.isfinite(np.asarray(getattr(spec, f), dtype=float))):
            raise ValueError(f"faults.{f} must be finite")
    if np.any(np.asarray(spec.dc_end_s) < np.asarray(spec.dc_start_s)):
        raise ValueError("faults.dc_end_s must be >= faults.dc_start_s")
    for f in ("dc_ramp_in_s", "dc_ramp_out_s", "dc_start_s", "bias_start_s", "effectiveness_start_s"):
        if np.any(np.asarray(getattr(spec, f)) < 0):
            raise ValueError(f"faults.{f} must be >= 0 s")
    width = np.asarray(spec.dc_end_s) - np.asarray(spec.dc_start_s)
    if np.any(np.asarray(spec.dc_ramp_in_s) + np.asarray(spec.dc_ramp_out_s) > width + 1e-9):
        raise ValueError("faults: dc_ramp_in_s + dc_ramp_out_s must not exceed the window length")
    if np.any(np.asarray(spec.bias_end_s) < np.asarray(spec.bias_start_s)):
        raise ValueError("faults.bias_end_s must be >= faults.bias_start_s")
    if np.any(np.abs(np.asarray(spec.bias_deg)) > 45):
        raise ValueError(f"faults.bias_deg must lie in [-45, 45] deg, got {spec.bias_deg}")
    eff = np.asarray(spec.effectiveness)
    if np.any((eff <= 0) | (eff > 1)):
        raise ValueError(f"faults.effectiveness must lie in (0, 1], got {eff}")
    if np.any(np.asarray(spec.effectiveness_end_s) < np.asarray(spec.effectiveness_start_s)):
        raise ValueError("faults.effectiveness_end_s must be >= faults.effectiveness_start_s")


# --------------------------------------------------------------------------------------------
# Inside the scan
# --------------------------------------------------------------------------------------------
class ActuatorCoefficients(NamedTuple):
    """Coefficients of the pitch actuator at one time (eqs. (5)-(7))."""

    wn2: object  # wn**2, 1/s^2
    wnxi: object  # wn*xi, 1/s
    effectiveness: object  # rho_eff, -
    bias_deg: object  # deg


def fault_indices(pitch, kind):
    """af1, af2 of dynamic-change ``kind`` (docs/MODEL.md 2) [derived]; 0 for kind 0 (none).

    ``(wn_X**2 - wn_N**2)/(wn_HL**2 - wn_N**2)`` and
    ``(wn_X*xi_X - wn_N*xi_N)/(wn_HAC*xi_HAC - wn_N*xi_N)``. Per-turbine pitch parameters get a
    trailing axis so they broadcast over the event axis of ``kind``.
    """
    ex = lambda v: jnp.asarray(v)[..., None]  # noqa: E731
    wn_n, xi_n = ex(pitch.wn_nominal), ex(pitch.xi_nominal)
    d1 = ex(pitch.wn_hl) ** 2 - wn_n**2
    d2 = ex(pitch.wn_hac) * ex(pitch.xi_hac) - wn_n * xi_n

    def pick(f):
        return jnp.where(kind == 1, f(pitch.wn_pw, pitch.xi_pw),
                         jnp.where(kind == 2, f(pitch.wn_hl, pitch.xi_hl),
                                   jnp.where(kind == 3, f(pitch.wn_hac, pitch.xi_hac), 0.0)))

    af1 = pick(lambda wn, xi: (ex(wn) ** 2 - wn_n**2) / d1)
    af2 = pick(lambda wn, xi: (ex(wn) * ex(xi) - wn_n * xi_n) / d2)
    return af1, af2


def _window(t, start, end, ramp_in, ramp_out):
    """1 inside [start, end], with linear ramps of the given lengths (0 = step)."""
    up = jnp.where(ramp_in > 0, jnp.clip((t - start) / jnp.maximum(ramp_in, 1e-12), 0.0, 1.0),
                   (t >= start).astype(t.dtype))
    down = jnp.where(ramp_out > 0, jnp.clip((end - t) / jnp.maximum(ramp_out, 1e-12), 0.0, 1.0),
                     (t <= end).astype(t.dtype))
    return jnp.minimum(up, down)


def actuator_coefficients(faults: FaultSpec, pitch, t) -> ActuatorCoefficients:
    """wn**2, wn*xi, effectiveness and bias at time ``t`` (convex blend of eq. (5))."""
    af1_k, af2_k = fault_indices(pitch, faults.dc_kind)
    w = _window(t, faults.dc_start_s, faults.dc_end_s, faults.dc_ramp_in_s, faults.dc_ramp_out_s)
    af1 = jnp.sum(w * af1_k, axis=-1)
    af2 = jnp.sum(w * af2_k, axis=-1)
    wn_n, xi_n = pitch.wn_nominal, pitch.xi_nominal
    wn2 = wn_n**2 + af1 * (pitch.wn_hl**2 - wn_n**2)
    wnxi = wn_n * xi_n + af2 * (pitch.wn_hac * pitch.xi_hac - wn_n * xi_n)
    in_bias = (t >= faults.bias_start_s) & (t <= faults.bias_end_s)
    in_eff = (t >= faults.effectiveness_start_s) & (t <= faults.effectiveness_end_s)
    bias = jnp.where(in_bias, faults.bias_deg, 0.0)
    eff = jnp.where(in_eff, faults.effectiveness, 1.0)
    return ActuatorCoefficients(wn2, wnxi, eff, bias)
