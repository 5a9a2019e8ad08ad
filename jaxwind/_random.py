"""Counter-based normal draws for use inside the time loop.

A draw is a pure function of (a turbine's two 32-bit seeds, a counter): the murmur3 finaliser
hashes the counter with the seeds, and the top 23 bits, as a uniform strictly inside (-1, 1), go through the
inverse normal CDF. Being counter-based, a turbine's draws do not depend on the batch, block or
chunk it runs in; the seeds come from the turbine's JAX key (``seeds_from_keys``). On CPU it is
several times cheaper per draw than ``jax.random.normal`` with a ``fold_in`` per step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def fmix32(x):
    """The murmur3 finaliser: a bijective avalanche mix of uint32 words."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def seeds_from_keys(keys):
    """Two uint32 seeds per key: shape ``(2, n)`` for keys of shape ``(n,)``."""
    return jax.vmap(lambda k: jax.random.bits(k, (2,), jnp.uint32))(keys).T


def counter_normal(seeds, counter, dtype):
    """Standard-normal draws, one per turbine, for the uint32-convertible ``counter``."""
    ctr = jnp.asarray(counter).astype(jnp.uint32)
    x = fmix32(fmix32(ctr + seeds[0]) ^ seeds[1])
    # 23 bits: (2**23 - 1) + 0.5 is exact in float32, so u stays strictly inside (-1, 1) (with 24
    # bits the top word rounded to u = 1 in float32 and erf_inv gave inf)
    u = ((x >> 9).astype(dtype) + 0.5) * (2.0 / 8388608.0) - 1.0
    return jnp.sqrt(jnp.asarray(2.0, dtype)) * jax.lax.erf_inv(u)
