import jax.numpy as jnp
import numpy as np
import pytest

from jaxwind._random import counter_normal, fmix32


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_extreme_words_give_finite_draws(dtype):
    # find counters whose hash is the largest and the smallest word: the uniform must stay inside (-1, 1)
    seeds = jnp.zeros((2, 1), jnp.uint32)
    ctr = jnp.arange(2**20, dtype=jnp.uint32)
    x = fmix32(fmix32(ctr + seeds[0]) ^ seeds[1])
    for c in (int(jnp.argmax(x)), int(jnp.argmin(x))):
        z = counter_normal(seeds, jnp.uint32(c), dtype)
        assert np.all(np.isfinite(np.asarray(z))) and abs(float(z[0])) < 6.0
    # the mapping itself at the extreme words
    for word in (0xFFFFFFFF, 0):
        u = ((jnp.uint32(word) >> 9).astype(dtype) + 0.5) * (2.0 / 8388608.0) - 1.0
        assert -1.0 < float(u) < 1.0


def test_draws_are_standard_normal():
    seeds = jnp.array([[1, 2, 3], [4, 5, 6]], jnp.uint32)
    z = np.asarray(counter_normal(seeds, jnp.arange(20000, dtype=jnp.uint32)[:, None], jnp.float64))
    assert z.shape == (20000, 3)
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1) < 0.02
    assert abs(np.mean(z**4) / np.mean(z**2) ** 2 - 3.0) < 0.15
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 0.03
