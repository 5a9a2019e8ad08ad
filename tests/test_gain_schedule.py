"""The IBC's tabulated gain schedule against the exact one (docs/MODEL.md 4.1), between the nodes.

``G(beta) = dTa/dbeta(18 m/s trim) / dTa/dbeta(full-load trim at beta)`` is computed here on its own:
the benchmark's Cp formula (paper A-5, docs/MODEL.md 1.1), the full-load trim wind solved by
``scipy.optimize.brentq`` for the aerodynamic torque that holds rated speed against the full-load
torque law, and the slope by automatic differentiation instead of the engine's central difference.
Between 0 and 6 deg G swings 0.93 -> 0.27 -> 2.35: linear interpolation on a 0.05 deg grid stays
within 0.3 % of it (max 0.26 %); the former 0.25 deg grid was 6.5 % off (at 0.645 deg: 0.391 against 0.367).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import jaxwind as jw
from jaxwind.aerodynamics import cp_formula
from jaxwind.controllers import gain_schedule, schedule_scale

P = jw.default_params()
TOL = 3e-3  # relative, of the 0.05 deg table against the exact G


def _required_torque():
    """The aerodynamic torque (N m) that holds rated rotor speed against the full-load torque law."""
    g, d = P.generator, P.drivetrain
    wr = g.rated_gen_speed / d.gear_ratio
    tg = min(max(g.rated_power / (g.efficiency * g.rated_gen_speed), g.torque_min), P.gen_torque_max)
    return wr, d.gear_ratio / d.efficiency * (tg + d.gen_friction * d.gear_ratio * wr) + d.rotor_friction * wr


WR, TA_REQ = _required_torque()


def aero_torque(v, beta):
    """``Ta = 0.5 rho pi R^3 V^2 Cp(lam, beta)/lam`` at rated rotor speed (N m)."""
    lam = P.rotor_radius * WR / v
    return 0.5 * P.air_density * math.pi * P.rotor_radius**3 * v**2 * cp_formula(lam, beta, jnp) / lam


_slope = jax.jit(jax.grad(aero_torque, argnums=1))  # dTa/dbeta, N m/deg


def exact_gain(beta):
    v = brentq(lambda v: float(aero_torque(v, beta)) - TA_REQ, 11.0, 60.0, xtol=1e-13)
    beta_18 = brentq(lambda b: float(aero_torque(18.0, b)) - TA_REQ, 0.0, 40.0, xtol=1e-13)
    return float(_slope(18.0, beta_18)) / float(_slope(v, beta))


@pytest.fixture(scope="module")
def points():
    """Pitches between the nodes from the table's start to 6 deg, 0.645 deg among them, and the exact G."""
    pitch0, step, _ = gain_schedule(P)
    rng = np.random.default_rng(7)
    beta = np.sort(np.concatenate([[0.645], rng.uniform(pitch0 + 1e-3, 6.0, 60)]))
    assert np.all(np.abs((beta - pitch0) / step - np.round((beta - pitch0) / step)) > 1e-3)  # not on a node
    return beta, np.array([exact_gain(b) for b in beta])


def test_the_exact_schedule_swings_where_the_table_must_be_fine(points):
    beta, g = points
    assert g[beta < 0.3].max() > 0.85 and g.min() < 0.3 and g[beta > 4.4].max() > 2.2
    assert abs(g[beta == 0.645][0] - 0.367) < 2e-3


def test_the_005_deg_table_is_within_0p3_percent_of_the_exact_schedule(points):
    beta, g = points
    sched = gain_schedule(P)
    assert sched[1] == pytest.approx(0.05)
    tab = np.asarray(schedule_scale(sched, jnp.asarray(beta)))
    err = np.abs(tab / g - 1)
    assert err.max() < TOL, (beta[np.argmax(err)], err.max())
    # the former 0.25 deg grid fails the same check (6.5 % at its worst, 0.391 against 0.367 at 0.645 deg)
    coarse = np.asarray(schedule_scale(gain_schedule(P, step_deg=0.25), jnp.asarray(beta)))
    assert np.abs(coarse / g - 1).max() > 0.05
    assert coarse[beta == 0.645][0] == pytest.approx(0.391, abs=2e-3)
