"""The tuning gradient in forward and in reverse mode (``jaxwind.tuning.per_turbine_value_and_grad``):
the same per-turbine derivatives, each turbine's own, through the whole closed loop (faults, the rate
limit, turbulence) in float64; the rule behind ``tune.gradient_mode = "auto"``; and the lockstep
runs (``Replicas``) and the gradient check using the mode they are given."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwind import study as st
from jaxwind.tuning import Batch, Replicas, TuneSpec, per_turbine_value_and_grad, reference_criteria
from jaxwind.tuning.gradient import check_gradient
from jaxwind.tuning.objective import FORWARD_MODE_MAX_VALUES, resolve_gradient_mode

STUDY = """
[study]
samples = 4
duration_s = 8
eval_start_s = 2
seed = 11
dtype = "float64"
[[controllers]]
kind = "ibc"
label = "ibc"
[inputs]
wind_speed = {dist = "uniform", low = 13, high = 20}
turbulence = "B"
fault_kind = {dist = "choice", values = ["none", "PW", "HL"]}
fault_onset_s = 2
fault_duration_s = 4
"""
NAMES = ("kp", "ki")


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    f = tmp_path_factory.mktemp("modes") / "s.toml"
    f.write_text(STUDY)
    study = st.load_study(f)
    rows = st.sample_inputs(study)
    b = Batch(study, rows, study.controllers[0], 8.0)
    x0 = np.log([4.0, 1.0])
    spec = TuneSpec()
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(b.forward({"kp": 4.0, "ki": 1.0})).items()}
    return study, rows, b, x0, spec, ref


@pytest.fixture(scope="module")
def grads(case):
    """Both modes' compiled per-turbine gradients on the batch (one program each, shared by the tests)."""
    study, rows, b, x0, spec, ref = case
    per = lambda V, dyn: b.turbine_risks(V, NAMES, ref, spec, dyn=dyn)  # noqa: E731
    return per, {m: jax.jit(lambda V, dyn, m=m: per_turbine_value_and_grad(per, V, dyn, mode=m))
                 for m in ("forward", "reverse")}


def test_forward_and_reverse_mode_give_every_turbine_its_own_gradient(case, grads):
    study, rows, b, x0, spec, ref = case
    per, vg = grads
    # every turbine at its own design, so that a gradient mixed across turbines would show
    V = jnp.asarray(x0[None] + np.random.default_rng(0).normal(0.0, 0.2, (len(rows), 2)))
    (rf, Gf), (rr, Gr) = [tuple(np.asarray(a) for a in vg[m](V, b.dyn)) for m in ("forward", "reverse")]
    np.testing.assert_allclose(rf, rr, rtol=1e-13)
    assert Gf.shape == (len(rows), 2) and np.all(np.isfinite(Gf)) and np.abs(Gf).max() > 1e-6
    np.testing.assert_allclose(Gf, Gr, rtol=1e-7, atol=1e-9 * np.abs(Gr).max())
    # turbine 0's row is the derivative of its own risk alone: central differences moving V[0] only
    h = 1e-5
    f = jax.jit(per)
    base = np.asarray(f(V, b.dyn))
    for i in range(2):
        e = jnp.zeros_like(V).at[0, i].set(h)
        up, down = np.asarray(f(V + e, b.dyn)), np.asarray(f(V - e, b.dyn))
        assert Gf[0, i] == pytest.approx((up[0] - down[0]) / (2 * h), rel=1e-4, abs=1e-8)
        assert np.all(up[1:] == base[1:])  # turbines are independent: the other rows do not move


def test_lockstep_runs_use_the_mode_they_are_given(case, grads):
    """Two runs side by side, each on its own half of the batch, in forward mode ("auto" for two
    values): each run's gradient is the mean of the reverse-mode per-turbine gradients of its half."""
    study, rows, b, x0, spec, ref = case
    _, vg = grads
    halves = [rows.iloc[:2].reset_index(drop=True), rows.iloc[2:].reset_index(drop=True)]
    X = np.stack([x0, x0 + 0.1])
    reps = Replicas(study, halves, study.controllers[0], 8.0, NAMES, spec, x0)
    assert reps.gradient_mode == "forward"
    f, g = reps.value_and_grad(X)
    # the halves' references are the start on them, as the batch's fixture reference is
    r, G = (np.asarray(a) for a in vg["reverse"](jnp.asarray(np.repeat(X, 2, axis=0)), b.dyn))
    np.testing.assert_allclose(f, r.reshape(2, 2).mean(axis=1), rtol=1e-12)
    np.testing.assert_allclose(g, G.reshape(2, 2, 2).mean(axis=1), rtol=1e-7)


def test_the_gradient_check_checks_the_mode_the_tuner_will_use(case):
    study, rows, b, x0, spec, ref = case
    choice, table = check_gradient(study, rows, study.controllers[0], 8.0, spec, NAMES, x0 + 0.05, x0,
                                   ["float64"], [None], 0.8, mode="forward")
    assert [r["gradient_mode"] for r in table] == ["forward"] and choice["gradient_mode"] == "forward"
    assert table[0]["cosine"] > 0.99  # float64, the full gradient: the derivative of what the differences see


def test_auto_mode_is_forward_for_few_values_and_reverse_for_many():
    assert resolve_gradient_mode("auto", 2) == "forward"
    assert resolve_gradient_mode("auto", FORWARD_MODE_MAX_VALUES) == "forward"
    assert resolve_gradient_mode("auto", FORWARD_MODE_MAX_VALUES + 1) == "reverse"
    assert resolve_gradient_mode("reverse", 2) == "reverse" and resolve_gradient_mode("forward", 40) == "forward"
    with pytest.raises(ValueError, match="tune.gradient_mode must be"):
        TuneSpec(gradient_mode="backward")
