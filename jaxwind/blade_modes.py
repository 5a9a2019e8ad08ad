"""The blades' first edgewise mode as a drivetrain freedom, from an ElastoDyn blade file.

An ElastoDyn blade file gives, per station along the flexible span, the mass density and the edgewise
stiffness, and the first edge mode's shape as a polynomial ``phi(x) = sum c_k x**k`` (k = 2..6, x the
fraction of the span from the root, ``phi(1) = 1``). With the blade's tip deflection ``q`` as its
coordinate (Rayleigh-Ritz, as ElastoDyn forms its modal mass and stiffness):

- modal mass ``M_qq = int m*phi**2 dr``, modal stiffness ``K_qq = int EI_edge*phi''**2 dr``, so the
  clamped-root frequency is ``w_e = sqrt(K_qq/M_qq)`` (no centrifugal stiffening: the standstill value);
- coupling with the rotor's rotation ``M_tq = int m*(r_hub + r)*cos(cone)*phi dr``.

In chain form (``parameters.BladeEdgeParams``) the collective mode of ``n_blades`` blades is the modal
inertia ``J_b = n_blades*M_tq**2/M_qq`` on the spring ``K_e = J_b*w_e**2``, with the damper
``B_e = 2*zeta*w_e*J_b`` of ElastoDyn's ``BldEdDmp(1)`` (per cent of critical).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .parameters import BladeEdgeParams

#: Quadrature points along the span (trapezoid rule on the stations linearly interpolated).
N_QUADRATURE = 4001


def _value(lines, key):
    for line in lines:
        parts = line.split()
        if len(parts) >= 2 and parts[1] == key:
            return float(parts[0])
    raise ValueError(f"ElastoDyn blade file: no {key} line")


def read_elastodyn_blade(path) -> dict:
    """The parts of an ElastoDyn blade file that the edge mode needs: ``fraction``, ``mass_density``
    (kg/m, times ``AdjBlMs``), ``edge_stiffness`` (N m^2, times ``AdjEdSt``) per station,
    ``edge_shape`` (the coefficients of x**2 .. x**6 of ``BldEdgSh``) and ``edge_damping_pct``."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"ElastoDyn blade file {path}: cannot be read ({exc})") from None
    n = int(_value(lines, "NBlInpSt"))
    start = next((i for i, l in enumerate(lines) if "DISTRIBUTED BLADE PROPERTIES" in l), None)
    if start is None:
        raise ValueError(f"ElastoDyn blade file {path}: no DISTRIBUTED BLADE PROPERTIES section")
    try:
        table = np.array([[float(v) for v in lines[start + 3 + i].split()[:6]] for i in range(n)])
    except (ValueError, IndexError):
        raise ValueError(f"ElastoDyn blade file {path}: the {n} station rows after the section header "
                         "must hold 6 numbers each") from None
    shape = [_value(lines, f"BldEdgSh({k})") for k in range(2, 7)]
    if abs(sum(shape) - 1.0) > 1e-3:
        raise ValueError(f"ElastoDyn blade file {path}: BldEdgSh coefficients must sum to 1 (phi(1) = 1), "
                         f"got {sum(shape):.6g}")
    return {"fraction": table[:, 0], "mass_density": table[:, 3] * _value(lines, "AdjBlMs"),
            "edge_stiffness": table[:, 5] * _value(lines, "AdjEdSt"), "edge_shape": np.array(shape),
            "edge_damping_pct": _value(lines, "BldEdDmp(1)")}


def edge_modal_properties(blade: dict, tip_radius_m: float, hub_radius_m: float, precone_deg: float = 0.0) -> dict:
    """``M_qq`` (kg), ``K_qq`` (N/m), ``M_tq`` (kg m) and the clamped-root frequency ``frequency_hz``
    of one blade's first edge mode (module docstring), over the span ``tip_radius_m - hub_radius_m``."""
    span = tip_radius_m - hub_radius_m
    if not span > 0:
        raise ValueError(f"tip_radius_m must exceed hub_radius_m, got {tip_radius_m} and {hub_radius_m}")
    x = np.linspace(0.0, 1.0, N_QUADRATURE)
    r = x * span
    m = np.interp(x, blade["fraction"], blade["mass_density"])
    ei = np.interp(x, blade["fraction"], blade["edge_stiffness"])
    c = blade["edge_shape"]
    phi = sum(ck * x ** (k + 2) for k, ck in enumerate(c))
    phi_xx = sum(ck * (k + 2) * (k + 1) * x ** k for k, ck in enumerate(c)) / span**2
    m_qq = float(np.trapezoid(m * phi**2, r))
    k_qq = float(np.trapezoid(ei * phi_xx**2, r))
    m_tq = float(np.trapezoid(m * (hub_radius_m + r) * math.cos(math.radians(precone_deg)) * phi, r))
    return {"M_qq": m_qq, "K_qq": k_qq, "M_tq": m_tq, "frequency_hz": math.sqrt(k_qq / m_qq) / (2 * math.pi),
            "blade_mass": float(np.trapezoid(m, r))}


def blade_edge_params(blade: dict, tip_radius_m: float, hub_radius_m: float, precone_deg: float = 0.0,
                      n_blades: int = 3) -> BladeEdgeParams:
    """The collective edge mode of ``n_blades`` blades in chain form (module docstring)."""
    p = edge_modal_properties(blade, tip_radius_m, hub_radius_m, precone_deg)
    j_b = n_blades * p["M_tq"] ** 2 / p["M_qq"]
    w_e = 2 * math.pi * p["frequency_hz"]
    return BladeEdgeParams(modal_inertia=j_b, stiffness=j_b * w_e**2,
                           damping=2 * blade["edge_damping_pct"] / 100.0 * w_e * j_b)


def torsion_frequencies_hz(rotor_inertia, gen_inertia_lss, shaft_stiffness, edge: BladeEdgeParams | None = None,
                           generator_locked: bool = False) -> np.ndarray:
    """The undamped torsional natural frequencies (Hz, ascending, the rigid-body 0 dropped) of the
    drivetrain: rotor (``rotor_inertia``, kg m^2), low-speed shaft (N m/rad) and generator
    (``gen_inertia_lss`` = Jg*Ng**2, kg m^2, or held with ``generator_locked``), with the blades' edge
    mode as a third inertia when ``edge`` is given: the eigenvalues of ``M^-1 K`` of the chain."""
    if edge is None:
        inertias, springs = [rotor_inertia], []
    else:
        inertias, springs = [edge.modal_inertia, rotor_inertia - edge.modal_inertia], [edge.stiffness]
    springs = springs + [shaft_stiffness]
    if not generator_locked:
        inertias = inertias + [gen_inertia_lss]
    n = len(inertias)
    k = np.zeros((n, n))
    for i, s in enumerate(springs):
        k[i, i] += s
        if i + 1 < n:
            k[i + 1, i + 1] += s
            k[i, i + 1] -= s
            k[i + 1, i] -= s
    w2 = np.sort(np.real(np.linalg.eigvals(np.linalg.solve(np.diag(inertias), k))))
    f = np.sqrt(np.clip(w2, 0.0, None)) / (2 * math.pi)
    return f[f > 1e-6]


__all__ = ["read_elastodyn_blade", "edge_modal_properties", "blade_edge_params", "torsion_frequencies_hz"]
