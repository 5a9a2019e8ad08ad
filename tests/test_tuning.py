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
from jaxwind.tuning import (CMA, MFO, Batch, RandomSearch, TuneSpec, incumbents, least_damping, minimize_cma,
                            minimize_gradient, minimize_gradient_lockstep, minimize_mfo, minimize_population_lockstep,
                            minimize_random, parse_tune, reference_criteria, risk, study_winds, tunable,
                            tunable_parameters, tune, turbine_risk)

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
    tr0 = b.forward(vals(x0))  # the batch's arrays as arguments: the compiled program tune's forward runs use
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(tr0).items()}
    # the barrier starts just below this batch's peak over-speed: it is active, the turbines run on
    peak = float(np.max(tr0["max_overspeed"]))
    spec = TuneSpec(overspeed_margin=max(peak - 0.01, 0.0), barrier_scale=0.01)
    assert np.all(np.asarray(tr0["flag_code"]) == 0) and peak > spec.overspeed_margin
    f = lambda x, dyn: risk(b.traced(vals(x), dyn=dyn), ref, spec, base, 12.0)  # noqa: E731  as tune's
    vg = jax.jit(jax.value_and_grad(f))
    value, grad = vg(x0, b.dyn)
    fj = lambda x: vg(x, b.dyn)[0]  # noqa: E731  the differences' values: the same compiled program, one compile less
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
    tr_h = b.forward(healthy)  # one compiled program for both designs (the batch's arrays as arguments)
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(tr_h).items()}
    wild = {"lam": jnp.array([b.controller.lam] * 3 + [1000.0])}
    tr_w = b.forward(wild)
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


def test_cma_restarts_when_converged_and_spends_the_budget():
    """A population of 2 on a smooth bowl converges within a few hundred evaluations: the search
    restarts from its best point instead of running its step size below the float range (which
    ends in NaN candidates and an exception inside ``cma``)."""
    target = np.array([0.4, -0.7])

    def pop_f(pop):
        return np.sum((np.asarray(pop) - target) ** 2, axis=1)

    lo, hi = np.full(2, -2.0), np.full(2, 2.0)
    opt = CMA(np.zeros(2), lo, hi, 2, 0, sigma=0.3)
    from jaxwind.tuning import minimize_population_lockstep
    recs = minimize_population_lockstep([opt], lambda X, owner: pop_f(X), 6000, x0=np.zeros(2))
    assert len(recs) == 6000
    X = np.array([q["x"] for q in recs])
    assert np.isfinite(X).all() and ((X >= lo) & (X <= hi)).all()
    assert opt.restarts >= 1
    assert min(q["value"] for q in recs) < 1e-10
    np.testing.assert_allclose(opt.best_x, target, atol=1e-5)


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
train_samples = 4
batch_min = 2
snr_min = 1e6
holdout_samples = 2
population = 2
bootstrap = 50
"""
    study, doc = _study(tmp_path, kind="ibc", duration=6, dtype="float32", extra=extra)
    spec = parse_tune(doc)
    res = tune(study, spec, tmp_path / "o", progress=False)
    h = res["history"]
    assert set(h.method) == {"gradient", "random", "cma", "mfo"}
    # equal budgets in forward-equivalents: no population method used more than the gradient's
    used = h.groupby("method").forward_equivalents.max()
    assert (used <= used["gradient"] + 1e-9).all() and (used >= used["gradient"] - spec.population).all()
    assert res["backward_cost_fe"] >= 0
    g = h[h.method == "gradient"]
    steps = g[g.phase == "step"]
    assert (~steps.full_horizon).sum() == 1 and steps.full_horizon.sum() == 1  # one step per stage of the curriculum
    # the multi-start: the start and starts - 1 quasi-random designs, every one counted in the budget
    ms = g[g.phase.isin(["start", "multistart"])]
    assert len(ms) == spec.starts and (np.diff(ms.forward_equivalents) > 0).all()
    # the gradient check ran at the full horizon and its cosine is recorded; every step records its SNR
    chk = g[(g.phase == "gradient check") & np.isfinite(g.gradcheck_cosine)]
    assert len(chk) >= 1 and res["gradient_check"]["cosine"] in list(chk.gradcheck_cosine)
    assert np.isfinite(steps.snr).all() and (steps.snr >= 0).all()
    # the SNR rule (snr_min far above what 2 turbines give) doubled the batch from batch_min to train_samples,
    # and the wall times (the second budget) grow with the evaluations
    assert list(steps.train_turbines) == [2, 4] and res["gradient_train_turbines"] == 4
    assert (np.diff(g.wall_s) >= 0).all() and (h.groupby("method").wall_s.max() > 0).all()
    assert res["backward_cost"]["calls"] >= 5 and len(res["backward_cost"]["gradient_times_s"]) >= 5
    ev = res["evaluation"].set_index("design")
    start = ev.loc["start"]
    assert start.kp == pytest.approx(4.0) and start["torque.filter_hz"] == pytest.approx(1.0)
    assert start.risk == pytest.approx(3 * spec.cap * np.tanh(1 / spec.cap), rel=1e-5)  # no barrier active
    d = res["differences"]
    assert {f"{m}@100" for m in spec.methods} <= set(d.design)
    assert (d.ci_low <= d.mean_difference + 1e-12).all() and (d.mean_difference <= d.ci_high + 1e-12).all()
    saved = json.loads((tmp_path / "o" / "tuned.json").read_text())
    for m in spec.methods:
        lo, hi = IBC.tunable["kp"]
        assert lo <= saved["tuned"][m]["kp"] <= hi
        # the screen's outcome is stored; a returned design passed it, or it is the start with the reason
        sc = saved["screen"][m]
        assert sc["returned"] in ("tuned", "fallback", "start")
        assert sc["passed"] or sc["returned"] == "start"
        if sc["returned"] != "tuned":
            assert sc["tuned_failed"]
        assert sc["min_damping_ratio"] > 0 or sc["returned"] == "start"
        assert sc["winds_m_s"] == pytest.approx([17, 18, 19, 20, 21])
    assert (tmp_path / "o" / "tune_convergence.png").exists()


def test_segment_gradient_is_the_full_one_over_one_segment_and_matches_finite_differences(tmp_path):
    study, _ = _study(tmp_path, kind="ibc", duration=8)
    rows = st.sample_inputs(study)[:2]
    spec = TuneSpec()
    full = Batch(study, rows, study.controllers[0], 8.0)
    segs = Batch(study, rows, study.controllers[0], 8.0, copies=2)  # copy 0: one 8 s segment, copy 1: 2 s ones
    ref = {k: jnp.asarray(v) for k, v in reference_criteria(full.forward({"kp": 4.0, "ki": 1.0})).items()}
    ref2 = {k: jnp.tile(v, 2) for k, v in ref.items()}

    def f_full(x):
        return risk(full.traced({"kp": jnp.exp(x[0]), "ki": jnp.exp(x[1])}), ref, spec, full.controller, 8.0)

    def f_segs(X):  # X (2, 2): each copy its own design
        t = segs.traced({"kp": jnp.exp(X[:, 0]), "ki": jnp.exp(X[:, 1])}, segment_s=[8.0, 2.0])
        r = turbine_risk(t, ref2, spec, segs.controller, 8.0).reshape(2, -1).mean(axis=1)
        return jnp.sum(r), r

    x = jnp.log(jnp.array([5.0, 1.3]))
    vg_full = jax.jit(jax.value_and_grad(f_full))
    v_full, g_full = vg_full(x)
    (_, v), g = jax.jit(jax.value_and_grad(f_segs, has_aux=True))(jnp.stack([x, x]))
    # one segment (the whole horizon) is the full gradient, to round-off
    np.testing.assert_allclose(float(v[0]), float(v_full), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g[0]), np.asarray(g_full), rtol=1e-10, atol=1e-14)
    fj = lambda x: vg_full(x)[0]  # noqa: E731  the differences' values: the same compiled program
    h = 1e-5
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (float(fj(x + e)) - float(fj(x - e))) / (2 * h)
        assert float(g[0][i]) == pytest.approx(fd, rel=1e-4, abs=1e-8)
    assert np.linalg.norm(np.asarray(g_full)) > 1e-3
    # 2 s segments: the same value (truncation changes only the gradient), another, finite gradient
    np.testing.assert_allclose(float(v[1]), float(v_full), rtol=1e-12)
    assert not np.allclose(np.asarray(g[1]), np.asarray(g_full), rtol=1e-6, atol=0)
    assert np.all(np.isfinite(np.asarray(g[1])))


def test_trust_region_reaches_a_start_a_decade_away_where_adam_does_not():
    target = np.array([np.log(8.0), np.log(20.0)])  # a decade and more from the start (0, 0)
    lo, hi = np.full(2, -4.0), np.full(2, 4.0)
    f = lambda x: jnp.sum((x - target) ** 2)  # noqa: E731
    vg = jax.jit(jax.value_and_grad(f))
    tr, _ = minimize_gradient(lambda x, s: vg(x), np.zeros(2), lo, hi, 10, 0.15, 1.0, rule="trust-region")
    ad, _ = minimize_gradient(lambda x, s: vg(x), np.zeros(2), lo, hi, 10, 0.15, 1.0, rule="adam")
    best_tr = min(q["value"] for q in tr)
    best_ad = min(q["value"] for q in ad)
    # Adam's steps of at most ~lr per coordinate cover 1.5 of the 2.1 and 3.0 log units in ten steps
    assert best_tr < 0.01 * float(f(np.zeros(2))) and best_ad > 0.15 * float(f(np.zeros(2)))
    # the trust region never leaves a better point for a worse one: the incumbents' values fall
    inc = [q["value"] for q in tr if q["accepted"]]
    assert all(b < a for a, b in zip(inc, inc[1:]))


def test_lockstep_runs_are_the_independent_runs():
    lo, hi = np.full(2, -2.0), np.full(2, 2.0)
    targets = np.array([[0.5, -0.3], [-1.0, 1.2]])

    def values(X, owner):  # run i's objective has its own optimum
        return np.sum((np.asarray(X) - targets[np.asarray(owner)]) ** 2, axis=1)

    for make in (lambda s: RandomSearch(np.zeros(2), lo, hi, 4, s), lambda s: CMA(np.zeros(2), lo, hi, 4, s, 0.3),
                 lambda s: MFO(np.zeros(2), lo, hi, 4, s, generations=5)):
        both = minimize_population_lockstep([make(1), make(2)], values, 21, x0=np.zeros(2))
        for i, seed in enumerate((1, 2)):
            alone = minimize_population_lockstep([make(seed)], lambda X, o, i=i: values(X, np.full(len(X), i)), 21,
                                                 x0=np.zeros(2))
            mine = [q for q in both if q["replica"] == i]
            assert len(mine) == len(alone) <= 21
            for a, b in zip(mine, alone):
                np.testing.assert_array_equal(a["x"], b["x"])
                assert a["value"] == b["value"]
    # gradient runs in lockstep, each its own rule, are the runs alone
    vg1 = jax.jit(jax.vmap(jax.value_and_grad(lambda x, t: jnp.sum((x - t) ** 2))))
    vg = lambda X, s: tuple(np.asarray(a) for a in vg1(jnp.asarray(X), jnp.asarray(targets)))  # noqa: E731
    both = minimize_gradient_lockstep(vg, np.zeros((2, 2)), lo, hi, 8, rule=["trust-region", "adam"])
    for i, rule in enumerate(("trust-region", "adam")):
        alone = minimize_gradient_lockstep(lambda X, s, i=i: tuple(a[i:i + 1] for a in vg(np.repeat(X, 2, axis=0), s)),
                                           np.zeros(2), lo, hi, 8, rule=rule)
        mine = [q for q in both if q["replica"] == i]
        for a, b in zip(mine, alone):
            np.testing.assert_allclose(a["x"], b["x"], rtol=0, atol=1e-12)
    # the anytime incumbents: the best after each budget, never worse with more budget
    inc = incumbents(both, [1, 3, 8])
    for i in range(2):
        vals = [inc[(i, b)][1] for b in (1, 3, 8)]
        assert vals[0] == both[i]["value"] and vals[0] >= vals[1] >= vals[2]


def test_screen_linearisation_finds_the_damped_defaults_and_an_undamped_gain(tmp_path):
    study, _ = _study(tmp_path, kind="ibc", duration=6)
    winds = study_winds(study)
    np.testing.assert_allclose(winds, [17, 18, 19, 20, 21])
    names = ("kp", "ki")
    res = least_damping(study, study.controllers[0], names, np.log([[4.0, 1.0], [40.0, 10.0]]), winds[[0, -1]])
    assert res[0][0] > 0
    assert res[1][0] < res[0][0]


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


def test_tpe_improves_on_the_start_of_a_quadratic():
    pytest.importorskip("optuna")
    from jaxwind.tuning import minimize_tpe

    target = np.array([0.3, -1.2])
    evals = minimize_tpe(lambda P: np.sum((np.asarray(P) - target) ** 2, axis=1), np.zeros(2), np.full(2, -3.0),
                         np.full(2, 3.0), 60, 6, 0)
    assert len(evals) == 60
    np.testing.assert_allclose(evals[0][0], 0.0)
    assert min(v for _, v in evals) < 0.1 * evals[0][1]
