"""The robust mean of the turbines' gradients (``tune.turbine_clip``): every turbine's own gradient
from one backward pass, and the clip to a multiple of the batch's median norm."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwind.tuning import Batch, Replicas, clipped_mean, parse_tune, turbine_risk

from test_tune_smoothing import small_case  # the same small float64 IBC study


def _numpy_clipped_mean(G, clip):
    G = np.where(np.isfinite(G), G, 0.0)
    norm = np.linalg.norm(G, axis=-1)
    bound = clip * np.median(norm)
    scale = np.minimum(1.0, bound / np.maximum(norm, 1e-300)) if bound > 0 else np.ones_like(norm)
    return (G * scale[:, None]).mean(axis=0)


def test_clipped_mean_bounds_an_outlier_and_drops_non_finite_gradients():
    G = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [300.0, -400.0]])  # norms 1, 1, 1, 500
    out = np.asarray(clipped_mean(jnp.asarray(G), 3.0))
    # the outlier is scaled to 3 x the median norm (1), its direction kept
    expected = (G[:3].sum(axis=0) + np.array([0.6, -0.8]) * 3.0) / 4
    np.testing.assert_allclose(out, expected, rtol=1e-12)
    np.testing.assert_allclose(out, _numpy_clipped_mean(G, 3.0), rtol=1e-12)
    # a factor above every norm leaves the plain mean
    np.testing.assert_allclose(np.asarray(clipped_mean(jnp.asarray(G), 1e4)), G.mean(axis=0), rtol=1e-12)
    # a non-finite turbine gradient counts as zero, not as NaN
    bad = G.copy()
    bad[1] = [np.nan, np.inf]
    out = np.asarray(clipped_mean(jnp.asarray(bad), 3.0))
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out, _numpy_clipped_mean(bad, 3.0), rtol=1e-12)
    # batched over leading axes (one batch per replica), and all-zero gradients stay zero
    both = np.stack([G, np.zeros_like(G)])
    out = np.asarray(clipped_mean(jnp.asarray(both), 3.0))
    np.testing.assert_allclose(out[0], expected, rtol=1e-12)
    np.testing.assert_array_equal(out[1], 0.0)


def test_per_turbine_gradients_are_each_turbines_own_and_the_clip_acts_on_them(tmp_path):
    study, rows, names, x0, spec = small_case(tmp_path)
    X = (x0 + np.array([0.3, -0.2]))[None]  # away from the reference design
    # two runs side by side on the same turbines, one program: run 0 the plain mean of the turbines'
    # gradients, run 1 the clip with a factor of 1 (every turbine above the median is clipped)
    both = Replicas(study, [rows, rows], study.controllers[0], 6.0, names, spec, x0, turbine_clip=[0.0, 1.0])
    f, g = both.value_and_grad(np.repeat(X, 2, axis=0))
    f0, g0, f1, g1 = f[0], g[0], f[1], g[1]
    # independently: the per-turbine risks and their Jacobian with respect to the shared design by a
    # backward pass per turbine (jax.jacrev, whichever mode Replicas uses), every turbine's row its
    # own gradient
    b = Batch(study, rows, study.controllers[0], 6.0)
    ref = {k: v[:len(rows)] for k, v in both.reference.items()}

    def per_turbine(x):
        t = b.traced({n: jnp.exp(x[i]) for i, n in enumerate(names)})
        r = turbine_risk(t, ref, spec, b.controller, 6.0)
        return r, r

    J, r = jax.jit(jax.jacrev(per_turbine, has_aux=True))(jnp.asarray(X[0]))
    J = np.asarray(J)
    assert J.shape == (len(rows), 2)
    assert f0 == pytest.approx(float(np.mean(r)), rel=1e-10)
    np.testing.assert_allclose(g0, J.mean(axis=0), rtol=1e-8, atol=1e-12)
    # with the clip: the robust mean of those rows
    assert f1 == pytest.approx(f0, rel=1e-12)
    np.testing.assert_allclose(g1, _numpy_clipped_mean(J, 1.0), rtol=1e-8, atol=1e-12)
    norms = np.linalg.norm(J, axis=1)
    assert norms.max() > 1.05 * np.median(norms)  # so the clip did act here
    assert np.linalg.norm(g1 - g0) > 1e-6 * np.linalg.norm(g0)


def test_turbine_clip_option():
    assert parse_tune({"tune": {"turbine_clip": 3}}).turbine_clip == 3
    assert parse_tune({"tune": {}}).turbine_clip == 0.0
    for bad in (0.5, -1.0, float("nan"), True, "3"):
        with pytest.raises(ValueError, match="tune.turbine_clip"):
            parse_tune({"tune": {"turbine_clip": bad}})
