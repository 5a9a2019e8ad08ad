"""Tuning: the objective's gradient, its bound, the optimisers on a toy problem, and a tiny run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from jaxwind import study as st
from jaxwind.controllers import IBC, AdaptivePID, MFOPID
from jaxwind.torque import TorqueController
from jaxwind.tuning import (Batch, TuneSpec, minimize_cma, minimize_gradient, minimize_mfo, minimize_random,
                            parse_tune, reference_criteria, risk, tunable, tunable_parameters, tune, turbine_risk)

STUDY = """
[study]
samples = 4
duration_s = {duration}
eval_start_s = 2
seed = 5
dtype = "{dtype}"
[[controllers]]
kind = "{kind}"
[inputs]
wind_speed = {{dist = "uniform", low = 17, high = 21}}
turbulence = "B"
fault_kind = {{dist = "choice", values = ["none", "HL"]}}
fault_onset_s = 3
"""


def _study(tmp_path, kind="adaptive-pid", duration=12, dtype="float64", extra=""):
    f = tmp_path / "t.toml"
    text = STUDY.format(kind=kind, duration=duration, dtype=dtype) + extra
    f.write_text(text)
    return st.load_study(f), tomllib.loads(text)


def test_gradient_matches_central_differences_near_the_over_speed_limit(tmp_path):
    study, _ = _study(tmp_path)
    rows = st.sample_inputs(study)[:2]
    b = Batch(study, rows, study.controllers[0], 12.0)
    base = b.controller
    names = ("lam", "lD0")
    x0 = jnp.log(jnp.array([base.lam, base.lD0]))
    vals = lambda x: {n: jnp.exp(x[i]) for i, n in enumerate(names)}
    tr0 = jax.jit(b.traced)(vals(x0))
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(tr0).items()}
    # the barrier starts just below this batch's peak over-speed: it is active, the turbines run on
    peak = float(np.max(tr0["max_overspeed"]))
    spec = TuneSpec(overspeed_margin=max(peak - 0.01, 0.0), barrier_scale=0.01)
    assert np.all(np.asarray(tr0["flag_code"]) == 0) and peak > spec.overspeed_margin
    f = lambda x: risk(b.traced(vals(x)), ref, spec, base, 12.0)
    value, grad = jax.jit(jax.value_and_grad(f))(x0)
    fj = jax.jit(f)
    h = 1e-4
    for i in range(len(names)):
        e = jnp.zeros(len(names)).at[i].set(h)
        fd = (float(fj(x0 + e)) - float(fj(x0 - e))) / (2 * h)
        assert float(grad[i]) == pytest.approx(fd, rel=2e-3, abs=1e-6), names[i]
    assert np.linalg.norm(np.asarray(grad)) > 1e-4  # the barrier and the criteria move with the design
    # with the over-speed margin above every peak and a drift horizon the paper's law can keep, the
    # barrier adds nothing: the start's risk is 3 s(1)
    spec_off = TuneSpec(overspeed_margin=1.0, drift_horizon_s=1.0)
    r0 = float(risk(tr0, ref, spec_off, base, 12.0))
    assert r0 == pytest.approx(3 * spec_off.cap * np.tanh(1 / spec_off.cap), rel=1e-9)


def test_one_diverging_turbine_moves_the_objective_by_a_bounded_amount(tmp_path):
    study, _ = _study(tmp_path, duration=10)
    rows = st.sample_inputs(study)
    b = Batch(study, rows, study.controllers[0], 10.0)
    spec = TuneSpec()
    healthy = {"lam": jnp.full(4, b.controller.lam)}
    tr_h = jax.jit(b.traced)(healthy)
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(tr_h).items()}
    wild = {"lam": jnp.array([b.controller.lam] * 3 + [1000.0])}
    tr_w = jax.jit(b.traced)(wild)
    raw = float(tr_w["C2"][3] / ref["C2"][3])
    assert int(tr_w["flag_code"][3]) > 0 or raw > spec.cap  # turbine 3 did diverge
    r_h = np.asarray(turbine_risk(tr_h, ref, spec, b.controller, 10.0))
    r_w = np.asarray(turbine_risk(tr_w, ref, spec, b.controller, 10.0))
    np.testing.assert_allclose(r_w[:3], r_h[:3], rtol=1e-12)  # the others do not see it
    assert 0 < r_w[3] <= spec.r_max
    change = float(np.mean(r_w) - np.mean(r_h))
    assert 0 < change <= spec.r_max / 4


def test_the_optimisers_reach_the_optimum_of_a_quadratic():
    target = np.array([0.3, -1.2, 2.0])
    lo, hi = np.full(3, -3.0), np.full(3, 3.0)

    def f(x):
        return jnp.sum((x - target) ** 2)

    vg = jax.jit(jax.value_and_grad(f))
    hist, x = minimize_gradient(lambda x, s: vg(x), np.zeros(3), lo, hi, 300, 0.05, 10.0)
    np.testing.assert_allclose(x, target, atol=2e-3)
    assert hist[-1]["value"] < 1e-4 < hist[0]["value"]
    # the box: an optimum outside it ends on the boundary
    _, xb = minimize_gradient(lambda x, s: vg(x), np.zeros(3), lo, np.array([3.0, 3.0, 1.0]), 300, 0.05, 10.0)
    np.testing.assert_allclose(xb, [0.3, -1.2, 1.0], atol=2e-3)
    # non-finite gradient components are skipped, not propagated
    vg_nan = lambda x, s: (f(x), jnp.where(jnp.arange(3) == 0, jnp.nan, jax.grad(f)(x)))
    _, xn = minimize_gradient(vg_nan, np.zeros(3), lo, hi, 300, 0.05, 10.0)
    assert xn[0] == 0.0 and np.allclose(xn[1:], target[1:], atol=2e-3)

    def pop_f(pop):
        return np.sum((np.asarray(pop) - target) ** 2, axis=1)

    for run, budget, tol in ((minimize_cma, 400, 1e-3), (minimize_mfo, 401, 5e-2), (minimize_random, 400, 1.0)):
        evals = run(pop_f, np.zeros(3), lo, hi, budget, 8, 0)
        assert len(evals) <= budget
        np.testing.assert_allclose(evals[0][0], 0.0)  # the start comes first
        assert min(v for _, v in evals) < tol, run.__name__


def test_controllers_declare_tunable_values_within_their_ranges():
    for comp in (AdaptivePID(), IBC(), MFOPID(), TorqueController()):
        box = tunable(comp)
        assert box
        for name, (lo, hi) in box.items():
            assert 0 < lo < float(getattr(comp, name)) < hi, (comp.name, name)
    assert set(tunable_parameters(IBC(), TorqueController())) == {"kp", "ki", "torque.filter_hz"}


def test_tune_ibc_gains_and_torque_filter_end_to_end(tmp_path):
    extra = """
[tune]
parameters = ["kp", "torque.filter_hz"]
iterations = 2
horizons_s = [4, 6]
train_samples = 2
holdout_samples = 2
population = 2
bootstrap = 50
"""
    study, doc = _study(tmp_path, kind="ibc", duration=6, dtype="float32", extra=extra)
    spec = parse_tune(doc)
    res = tune(study, spec, tmp_path / "o", progress=False)
    h = res["history"]
    assert set(h.method) == {"gradient", "random", "cma", "mfo"}
    # equal budgets: no method used more full-horizon simulations than the gradient's
    used = h.groupby("method").simulations.max()
    assert (used <= used["gradient"] + 1e-9).all() and (used >= used["gradient"] - spec.population).all()
    g = h[h.method == "gradient"]
    assert (~g.full_horizon).sum() == 1 and g.full_horizon.sum() == 3  # the start, the second stage, the end
    ev = res["evaluation"].set_index("design")
    start = ev.loc["start"]
    assert start.kp == pytest.approx(4.0) and start["torque.filter_hz"] == pytest.approx(1.0)
    assert start.risk == pytest.approx(3 * spec.cap * np.tanh(1 / spec.cap), rel=1e-5)  # no barrier active
    d = res["differences"]
    assert set(d.design) == {f"{m}@100" for m in spec.methods}
    assert (d.ci_low <= d.mean_difference + 1e-12).all() and (d.mean_difference <= d.ci_high + 1e-12).all()
    saved = json.loads((tmp_path / "o" / "tuned.json").read_text())
    for m in spec.methods:
        lo, hi = IBC.tunable["kp"]
        assert lo <= saved["tuned"][m]["kp"] <= hi
    assert (tmp_path / "o" / "tune_convergence.png").exists()


@pytest.mark.parametrize("section, match", [
    ({"methods": ["adam"]}, "tune.methods"),
    ({"iterations": 0}, "tune.iterations"),
    ({"learning_rate": -1.0}, "tune.learning_rate"),
    ({"horizons_s": [600, 300]}, "tune.horizons_s"),
    ({"population": 1}, "tune.population"),
    ({"lr": 0.1}, "unknown key"),
])
def test_bad_tune_sections(section, match):
    with pytest.raises(ValueError, match=match):
        parse_tune({"tune": section})


def test_no_tune_table_and_untunable_parameters_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match=r"no \[tune\] table"):
        parse_tune({})
    study, doc = _study(tmp_path, kind="ibc", extra='[tune]\nparameters = ["lam"]\n')
    with pytest.raises(ValueError, match="not tunable.*allowed"):
        tune(study, parse_tune(doc), progress=False)
