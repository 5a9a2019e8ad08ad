"""Discrete filters shared by the controllers (sampled at the control step)."""

from __future__ import annotations

import jax.numpy as jnp


def low_pass(prev, x, corner_hz, dt):
    """One sample of a first-order low-pass (docs/MODEL.md 4.0): ``y += (1 - exp(-2*pi*fc*Ts))*(x - y)``,
    exact for a signal held over the sample; ``x`` itself when ``corner_hz`` is None."""
    if corner_hz is None:
        return x
    return prev + (1.0 - jnp.exp(-2.0 * jnp.pi * corner_hz * dt)) * (x - prev)
