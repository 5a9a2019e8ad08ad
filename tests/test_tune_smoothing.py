"""The smoothed gradient of the tuning objective (``tune.smoothing``) and the gradient's own precision
and step direction (``tune.gradient_dtype``, ``tune.trust_direction``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwind import study as st
from jaxwind.tuning import Batch, Replicas, TuneSpec, minimize_gradient_lockstep, parse_tune, smoothing_offsets, turbine_risk

STUDY = """
[study]
samples = 4
duration_s = 6
eval_start_s = 2
seed = 7
dtype = "float64"
[[controllers]]
kind = "ibc"
[inputs]
wind_speed = {dist = "uniform", low = 15, high = 21}
turbulence = "B"
"""


def test_offsets_come_in_antithetic_pairs():
    u = smoothing_offsets(5, 3, 0.2, seed=1)
    assert u.shape == (5, 3)
    np.testing.assert_array_equal(u[:2], -u[2:4])
    np.testing.assert_array_equal(u[4], 0.0)
    np.testing.assert_array_equal(smoothing_offsets(4, 2, 0.0), 0.0)
    big = smoothing_offsets(20000, 2, 0.2, seed=2)
    assert abs(big.std() - 0.2) < 0.005 and np.abs(big.sum(axis=0)).max() < 1e-9


def small_case(tmp_path):
    """The small study's ``(study, rows, names, x0, spec)``: the IBC's kp and ki from the defaults."""
    f = tmp_path / "s.toml"
    f.write_text(STUDY)
    study = st.load_study(f)
    return study, st.sample_inputs(study), ("kp", "ki"), np.log([4.0, 1.0]), TuneSpec()


def test_the_smoothed_objective_is_the_mean_over_the_offset_designs_and_its_gradient_is_exact(tmp_path):
    study, rows, names, x0, spec = small_case(tmp_path)
    sigma = 0.3
    reps = Replicas(study, [rows], study.controllers[0], 6.0, names, spec, x0, smoothing=sigma)
    value, grad = reps.value_and_grad(x0[None])
    # independently: each turbine j runs the design x0 + u_j, the risk is the mean of their risks
    u = smoothing_offsets(len(rows), 2, sigma)
    b = Batch(study, rows, study.controllers[0], 6.0)
    per = {n: jnp.exp(jnp.asarray(x0[i] + u[:, i])) for i, n in enumerate(names)}
    traced = b.forward  # the batch's compiled program (the one behind the reference of Replicas)
    expected = float(jnp.mean(turbine_risk(traced(per), reps.reference, spec, b.controller, 6.0)))
    assert value[0] == pytest.approx(expected, rel=1e-10, abs=1e-12)
    # and its gradient is the smoothed objective's: central differences of the same offsets' batch
    h = 1e-5
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        fp = reps.value_and_grad((x0 + e)[None])[0][0]
        fm = reps.value_and_grad((x0 - e)[None])[0][0]
        assert grad[0, i] == pytest.approx((fp - fm) / (2 * h), rel=1e-4, abs=1e-7)
    # without the offsets the same program gives the plain objective at x0 (the reference design: every
    # term s(1)), which the offsets do change
    same = {n: jnp.full(len(rows), np.exp(x0[i])) for i, n in enumerate(names)}
    plain = float(jnp.mean(turbine_risk(traced(same), reps.reference, spec, b.controller, 6.0)))
    assert plain == pytest.approx(3 * 5 * np.tanh(1 / 5), rel=1e-9)
    assert abs(value[0] - plain) > 1e-6


def test_steepest_direction_moves_a_coordinate_in_proportion_to_its_derivative():
    target = np.array([1.0, 0.0])
    scale = np.array([1.0, 0.01])  # the second coordinate barely matters

    def vg(X, s):
        d = (np.asarray(X) - target) * scale
        return np.sum(d * (np.asarray(X) - target), axis=1), 2 * d

    lo, hi = np.full(2, -3.0), np.full(2, 3.0)
    x0 = np.array([0.0, 0.5])
    adam = minimize_gradient_lockstep(vg, x0, lo, hi, 2, radius=0.5, direction="adam")
    steep = minimize_gradient_lockstep(vg, x0, lo, hi, 2, radius=0.5, direction="gradient")
    step_a, step_s = adam[1]["x"] - x0, steep[1]["x"] - x0
    # Adam's scaling: both coordinates move about alike at first; steepest: the second hardly moves
    assert abs(step_a[1]) > 0.5 * abs(step_a[0])
    assert abs(step_s[1]) < 0.01 * abs(step_s[0]) and np.linalg.norm(step_s) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="tune.trust_direction"):
        minimize_gradient_lockstep(vg, x0, lo, hi, 2, direction="newton")


@pytest.mark.parametrize("section, match", [
    ({"smoothing": -0.1}, "tune.smoothing"),
    ({"smoothing": 2.0}, "tune.smoothing"),
    ({"smoothing": True}, "tune.smoothing"),
    ({"gradient_dtype": "float16"}, "tune.gradient_dtype"),
    ({"trust_direction": "newton"}, "tune.trust_direction"),
])
def test_bad_gradient_options(section, match):
    with pytest.raises(ValueError, match=match):
        parse_tune({"tune": section})
