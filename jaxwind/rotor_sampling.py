"""Rotational sampling: the wind each blade sees as it turns (docs/MODEL.md 1.1).

With ``params.rotor_sampling`` set, blade ``b`` at azimuth ``psi_b = psi + 2*pi*b/3`` (``psi`` the plant
state ``azimuth``, 0 = blade 1 up, turning with the rotor) sees its own wind ``V_b``, and the rotor's
torque and thrust are the rotor table's at the mean of the three, ``V = (V_1 + V_2 + V_3)/3``
(``rotor_wind``): to first order in ``V_b - V`` the sum of each blade's third of the rotor's loads at
its own wind (the linear terms cancel; the quadratic ones, of the order of the blades' spread squared,
are left out), at the cost of one table look-up instead of three. The engine samples the blades'
winds at the azimuth of the start of each control step and holds their mean over the step, as it holds
the wind itself (``simulation.closed_loop_step``; the rotor turns 0.7 deg in a 0.01 s step at rated speed). So the blades' sampling of shear,
tower and turbulence reaches the drivetrain and the tower at 3P and its multiples, where one
rotor-averaged wind carries none of it. ``V_b`` is:

- for a wind of one speed per turbine (``(n,)``: the hub's), that speed times the power-law shear at
  the blade's effective point, ``((H + r_e*cos psi_b)/H)**alpha`` (``r_e = effective_radius_fraction*R``,
  ``H`` the hub height), which a uniform field (``alpha = 0``) leaves as it is;
- for a full-field wind (``wind.FieldWind``: ``(S, n)`` sector winds, sector ``j`` at azimuth
  ``2*pi*j/S``, each the area-weighted mean of the field along a blade pointing there), the sector
  winds interpolated linearly in azimuth (the field's own shear is in them);

then times the tower's potential-flow influence at the effective point (``tower_influence``).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

N_BLADES = 3
#: The blades' azimuth offsets, rad.
BLADE_OFFSETS = tuple(2 * math.pi * b / N_BLADES for b in range(N_BLADES))


def blade_azimuths(azimuth):
    """``(3, ...)``: each blade's azimuth (rad) from blade 1's."""
    return jnp.stack([azimuth + o for o in BLADE_OFFSETS])


def tower_influence(psi, params):
    """AeroDyn's baseline potential flow about the tower (``TwrPotent = 1``) at the blade's effective
    point: ``u/U = 1 - (D/2)**2*(x**2 - y**2)/(x**2 + y**2)**2`` with ``x`` the point's upwind distance
    from the tower axis (``apex_upwind + clearance_slope*r_e*(-cos psi)``), ``y = r_e*sin psi`` its
    lateral offset and ``D`` the tower's diameter at its height (linear from base to top); 1 where the
    point is above the tower top or above the hub."""
    s = params.rotor_sampling
    r_e = s.effective_radius_fraction * params.rotor_radius
    down = -jnp.cos(psi)  # > 0 below the hub
    z = params.tower.hub_height - r_e * down
    diameter = s.tower_base_diameter + (s.tower_top_diameter - s.tower_base_diameter) * jnp.clip(
        z / s.tower_top_height, 0.0, 1.0)
    x = s.apex_upwind + s.clearance_slope * r_e * jnp.maximum(down, 0.0)
    y = r_e * jnp.sin(psi)
    rho2 = x * x + y * y
    deficit = (0.5 * diameter) ** 2 * (x * x - y * y) / (rho2 * rho2)
    return jnp.where((down > 0) & (z <= s.tower_top_height), 1.0 - deficit, 1.0)


def power_law_shear(psi, params):
    """``((H + r_e*cos psi)/H)**alpha``: the shear at the blade's effective point relative to the hub."""
    s = params.rotor_sampling
    h = params.tower.hub_height
    r_e = s.effective_radius_fraction * params.rotor_radius
    return jnp.power(jnp.maximum(h + r_e * jnp.cos(psi), 1e-3) / h, s.shear_exponent)


def sector_interpolate(sector_winds, psi):
    """The sector winds ``(S, n)`` at the azimuths ``psi`` ``(3, n)`` (rad), linear in azimuth."""
    n_sectors = sector_winds.shape[0]
    u = jnp.mod(psi, 2 * math.pi) * (n_sectors / (2 * math.pi))
    i0 = jnp.floor(u)
    w = u - i0
    i0 = i0.astype(jnp.int32) % n_sectors
    i1 = (i0 + 1) % n_sectors
    v0 = jnp.take_along_axis(sector_winds, i0, axis=0)
    v1 = jnp.take_along_axis(sector_winds, i1, axis=0)
    return v0 + w * (v1 - v0)


def blade_winds(wind_speed, azimuth, params):
    """``(3, n)``: each blade's wind (m/s) from ``wind_speed`` ``(n,)`` (one speed per turbine) or
    ``(S, n)`` (sector winds) and blade 1's ``azimuth`` (rad) (module docstring)."""
    psi = blade_azimuths(azimuth)
    if jnp.ndim(wind_speed) == 2:
        v = sector_interpolate(wind_speed, psi)
    else:
        v = wind_speed * power_law_shear(psi, params)
    return v * tower_influence(psi, params)


def rotor_wind(wind_speed, azimuth, params):
    """``(n,)``: the mean of the three blades' winds (``blade_winds``), m/s: the wind of the rotor's loads."""
    return jnp.mean(blade_winds(wind_speed, azimuth, params), axis=0)


__all__ = ["rotor_wind", "N_BLADES", "blade_azimuths", "blade_winds", "power_law_shear", "sector_interpolate", "tower_influence"]
