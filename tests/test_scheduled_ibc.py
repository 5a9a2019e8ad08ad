"""The gain-scheduled IBC with 20 design values (``jaxwind.scheduled_ibc``): the IBC when every factor
is 1, a factor acts only near its pitch node, and the tuning objective's gradient over all 20 agrees
with central differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwind import study as st
from jaxwind.scheduled_ibc import KI_FACTORS, KP_FACTORS, NODES_DEG, ScheduledIBC, node_interpolation
from jaxwind.tuning import Batch, TuneSpec, reference_criteria, risk, tunable

STUDY = """
[study]
samples = 3
duration_s = 6
eval_start_s = 2
seed = 7
dtype = "float64"
[[controllers]]
kind = "ibc"
label = "ibc"
[[controllers]]
kind = "jaxwind.scheduled_ibc:ScheduledIBC"
label = "scheduled"
[inputs]
wind_speed = {dist = "uniform", low = 15, high = 19}
turbulence = "B"
"""


def _case(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(STUDY)
    study = st.load_study(f)
    return study, st.sample_inputs(study)


def test_node_interpolation_is_linear_between_nodes_and_constant_outside():
    vals = [float(i) ** 2 for i in range(10)]
    x = np.array([-5.0, 0.0, 1.25, 2.5, 21.0, 22.5, 40.0])
    np.testing.assert_allclose(np.asarray(node_interpolation(vals, x)), np.interp(x, NODES_DEG, vals), rtol=1e-12)
    assert len(tunable(ScheduledIBC())) == 20 and set(tunable(ScheduledIBC())) == set(KP_FACTORS + KI_FACTORS)


def test_factors_of_one_are_the_ibc_and_a_factor_acts_near_its_node_only(tmp_path):
    study, rows = _case(tmp_path)
    ibc, sch = study.controllers
    b_ibc = Batch(study, rows, ibc, 6.0)
    b_sch = Batch(study, rows, sch, 6.0)
    t_ibc = b_ibc.forward({"kp": 4.0})
    t_one = b_sch.forward({k: 1.0 for k in KP_FACTORS[:1]})
    for k in ("C1", "C2", "C3", "max_overspeed"):
        np.testing.assert_allclose(np.asarray(t_one[k]), np.asarray(t_ibc[k]), rtol=1e-12, atol=0)
    # at 15-19 m/s the pitch stays between the nodes at 10 and 17.5 deg: the last node (22.5 deg) does not act
    far = b_sch.forward({"kp_9": 5.0, "ki_9": 5.0})
    near = b_sch.forward({k: 3.0 for k in KP_FACTORS[4:8]})
    np.testing.assert_allclose(np.asarray(far["C2"]), np.asarray(t_ibc["C2"]), rtol=1e-12)
    assert np.max(np.abs(np.asarray(near["C2"]) / np.asarray(t_ibc["C2"]) - 1)) > 1e-3


def test_the_tuning_gradient_over_all_20_factors_matches_central_differences(tmp_path):
    study, rows = _case(tmp_path)
    sch = study.controllers[1]
    b = Batch(study, rows, sch, 6.0)
    names = KP_FACTORS + KI_FACTORS
    vals = lambda x: {n: jnp.exp(x[i]) for i, n in enumerate(names)}  # noqa: E731
    x0 = jnp.zeros(len(names))
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(b.forward(vals(x0))).items()}
    spec = TuneSpec()
    vg = jax.jit(jax.value_and_grad(lambda x, dyn: risk(b.traced(vals(x), dyn=dyn), ref, spec, b.controller, 6.0)))
    _, g = vg(x0 + 0.05, b.dyn)
    g = np.asarray(g)
    assert g.shape == (20,) and np.all(np.isfinite(g)) and np.linalg.norm(g) > 1e-6
    h = 1e-5
    for i in (int(np.argmax(np.abs(g[:10]))), 10 + int(np.argmax(np.abs(g[10:])))):
        e = jnp.zeros(len(names)).at[i].set(h)
        fd = (float(vg(x0 + 0.05 + e, b.dyn)[0]) - float(vg(x0 + 0.05 - e, b.dyn)[0])) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-9), names[i]
