"""Tuning against a DLC 1.2 ([tune.dlc], jaxwind.dlc_tuning): the rainflow DEL with its gradient, the
narrow-band surrogate, the barriers, the objective through the simulator, and bad input."""

import math

import fatpack
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwind import study as st
from jaxwind.dlc_tuning import (DLCObjective, narrowband_del, objective, rainflow_cycles, rainflow_del,
                                check_dlc_tune)
from jaxwind.loads import damage_equivalent_load
from jaxwind.tuning import minimize_gradient_lockstep


def _ar2(n, seed, f0=0.3, zeta=0.02, dt=0.05):
    """A lightly damped oscillator driven by white noise (a narrow-band Gaussian process around f0 Hz,
    like the tower's response), without filter edge effects."""
    rng = np.random.default_rng(seed)
    w = 2 * math.pi * f0 * dt
    r = math.exp(-zeta * w)
    a1, a2 = 2 * r * math.cos(w * math.sqrt(1 - zeta**2)), -r * r
    e = rng.normal(size=n + 500)
    y = np.zeros(n + 500)
    for k in range(2, n + 500):
        y[k] = a1 * y[k - 1] + a2 * y[k - 2] + e[k]
    return y[500:]


def _broadband(n, seed):
    rng = np.random.default_rng(seed)
    return _ar2(n, seed, f0=0.3, zeta=0.3) + 0.3 * _ar2(n, seed + 100, f0=2.0, zeta=0.1) + 0.05 * rng.normal(size=n)


# ---------------------------------------------------------------------------------------------
# The rainflow DEL and its gradient
# ---------------------------------------------------------------------------------------------
def test_rainflow_cycles_are_fatpacks_on_the_exact_reversals():
    for seed in range(3):
        y = _broadband(3000, seed)
        c = rainflow_cycles(y)
        mine = np.sort(np.abs(y[c[:, 0]] - y[c[:, 1]]))
        ref = np.sort(fatpack.find_rainflow_ranges(y, k=2**24))  # classes far finer than the signal's steps
        assert len(mine) == len(ref) > 100
        np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-5 * np.ptp(y))
        # the DLC's reported DEL (64 classes) differs only by that quantisation
        d = float(rainflow_del(jnp.asarray(y[None]), 4.0, 150.0)[0])
        assert d == pytest.approx(damage_equivalent_load(y, 4.0, 150.0), rel=0.03)


def test_rainflow_del_of_a_sine_is_the_closed_form_and_the_narrowband_one_is_2_to_the_1_over_m_high():
    amp, f, t_end, dt, m = 3.0, 0.4, 100.0, 0.01, 4.0
    t = np.arange(0, t_end, dt)
    y = amp * np.sin(2 * math.pi * f * t)
    exact = 2 * amp * f ** (1 / m)  # f*T cycles of range 2A over n_eq = T
    d = float(rainflow_del(jnp.asarray(y[None]), m, t_end)[0])
    assert d == pytest.approx(exact, rel=2e-3)
    nb = float(narrowband_del(jnp.asarray(y), m, dt))
    assert nb / exact == pytest.approx(2 ** (1 / m), rel=5e-3)


def test_narrowband_surrogate_approximates_and_ranks_the_rainflow_del_of_narrowband_loads():
    sig = [s * _ar2(6000, seed, f0=f0, zeta=0.01) for seed, (s, f0) in
           enumerate([(1.0, 0.3), (1.5, 0.3), (1.0, 0.5), (0.7, 0.35), (2.0, 0.25)])]
    x = np.stack(sig)
    rf = np.asarray(rainflow_del(jnp.asarray(x), 4.0, 300.0))
    nb = np.asarray(narrowband_del(jnp.asarray(x), 4.0, 0.05))
    # narrow band: Rayleigh amplitudes (Bendat), a few per cent conservative at a finite bandwidth and
    # within the sampling scatter of 75-150 cycles
    assert np.all((nb / rf > 0.97) & (nb / rf < 1.12)), nb / rf
    assert list(np.argsort(nb)) == list(np.argsort(rf))
    # a broad-band load: the narrow-band estimate is conservative (more damage than rainflow counts)
    yb = _broadband(6000, 9)
    assert float(narrowband_del(jnp.asarray(yb), 4.0, 0.05)) > float(rainflow_del(jnp.asarray(yb[None]), 4.0, 300.0)[0])


def test_del_gradients_agree_with_finite_differences():
    with jax.enable_x64(True):
        y = jnp.asarray(_broadband(2000, 3))
        v = jnp.asarray(np.random.default_rng(4).normal(size=2000))
        for fn in (lambda z: rainflow_del(z[None], 4.0, 100.0)[0], lambda z: narrowband_del(z, 4.0, 0.05)):
            g = jax.grad(fn)(y)
            assert bool(jnp.all(jnp.isfinite(g)))
            h = 1e-6
            fd = (fn(y + h * v) - fn(y - h * v)) / (2 * h)
            assert float(jnp.dot(g, v)) == pytest.approx(float(fd), rel=1e-5)


# ---------------------------------------------------------------------------------------------
# The barriers
# ---------------------------------------------------------------------------------------------
def _toy(x):
    """A design knob that lowers the DEL and costs energy: L = exp(-x), AEP = 1 - 0.02 x**2 (x >= 0)."""
    return {"L_tower_base_moment": jnp.exp(-x), "aep_mwh": 1.0 - 0.02 * x**2}


def test_aep_barrier_is_infinite_beyond_the_bound_and_zero_at_the_start():
    fig = {"max_overspeed": jnp.array([0.01, 0.02]), "flag_code": jnp.array([0, 0])}
    ref = {"L_tower_base_moment": 1.0, "aep_mwh": 1.0, "g": 0.02, "eps": 0.01, "g_max": 0.1, "mu": 0.01}
    w = (("tower_base_moment", 1.0),)
    j0, _ = objective(_toy(0.0), fig, ref, w, 1e-4)
    assert float(j0) == pytest.approx(1.0, abs=1e-3)  # the start: the DEL ratio 1, both barriers ~0
    x_edge = math.sqrt(0.01 / 0.02)  # loss = 0.02 x**2 reaches 1 %
    assert math.isfinite(float(objective(_toy(0.99 * x_edge), fig, ref, w, 1e-4)[0]))
    assert float(objective(_toy(1.01 * x_edge), fig, ref, w, 1e-4)[0]) == math.inf
    flagged = {**fig, "flag_code": jnp.array([0, 3])}
    assert float(objective(_toy(0.1), flagged, ref, w, 1e-4)[0]) == math.inf
    over = {**fig, "max_overspeed": jnp.array([0.01, 0.2])}
    assert float(objective(_toy(0.1), over, ref, w, 1e-4)[0]) == math.inf


@pytest.mark.parametrize("eps", [0.002, 0.01])
def test_a_tight_aep_bound_is_active_and_keeps_the_tuned_design_within_it(eps):
    fig = {"max_overspeed": jnp.array([0.01]), "flag_code": jnp.array([0])}
    w = (("tower_base_moment", 1.0),)

    def run(bound):
        ref = {"L_tower_base_moment": 1.0, "aep_mwh": 1.0, "g": 0.01, "eps": bound, "g_max": 0.1, "mu": 0.01}
        f = jax.value_and_grad(lambda x: objective(_toy(jnp.exp(x[0])), fig, ref, w, 1e-3)[0])

        def vg(X, stage):
            v, g = f(jnp.asarray(X[0]))
            return np.array([float(v)]), np.asarray(g)[None]

        recs = minimize_gradient_lockstep(vg, np.array([math.log(0.05)]), np.array([-5.0]), np.array([2.0]), 40)
        best = min((q for q in recs if np.isfinite(q["value"])), key=lambda q: q["value"])
        x = math.exp(best["x"][0])
        return 0.02 * x**2  # the tuned design's AEP loss

    loose, tight = run(0.5), run(eps)
    assert loose > eps  # unconstrained, the optimum spends more energy than the tight bound allows
    assert 0.5 * eps < tight <= eps  # the bound binds: the design stops at it, not before


# ---------------------------------------------------------------------------------------------
# Through the simulator (one small batch, one compiled program)
# ---------------------------------------------------------------------------------------------
SMALL = """
[study]
name = "tune_dlc_test"
samples = 1
duration_s = 30
eval_start_s = 5
seed = 3
[[controllers]]
kind = "ibc"
[dlc]
bins = {low = 10, high = 14, step = 4}
seeds = 2
turbulence = "B"
turbine_class = "I"
[loads]
sample_s = 0.05
[tune]
parameters = ["kp", "ki"]
methods = ["gradient"]
iterations = 4
trust_radius = 0.3
[tune.dlc]
train_seeds = 1
holdout_seeds = 2
overspeed_max = 0.2
"""


@pytest.fixture(scope="module")
def small_objective(tmp_path_factory):
    f = tmp_path_factory.mktemp("tdlc") / "s.toml"
    f.write_text(SMALL)
    s = st.load_study(f)
    return DLCObjective(s, s.tune)


def test_the_dlc_objective_gradient_agrees_with_finite_differences(small_objective):
    obj = small_objective
    assert obj.batch.n == 2 and set(obj.rows.wind_seed % 1000) == {500}  # training seeds are not the DLC's
    j0, g0, rec = obj.value_and_grad(obj.x0)
    assert j0 == pytest.approx(1.0, abs=1e-5) and rec["flagged"] == 0
    assert np.all(np.isfinite(g0)) and np.linalg.norm(g0) > 0
    h = 0.02
    for i in range(len(obj.x0)):
        e = np.zeros(len(obj.x0))
        e[i] = h
        fd = (obj.value_and_grad(obj.x0 + e)[0] - obj.value_and_grad(obj.x0 - e)[0]) / (2 * h)
        assert g0[i] == pytest.approx(fd, rel=0.15, abs=0.02 * np.abs(g0).max())


def test_a_tight_aep_bound_through_the_simulator_keeps_every_accepted_design_within_it(small_objective):
    obj = small_objective
    tight = 1e-6
    hist = obj.minimize(iterations=4, ref=obj.reference(aep_loss_max=tight))
    acc = hist[hist.accepted.astype(bool)]
    assert len(acc) >= 1 and np.all(acc.aep_loss < tight)
    assert np.all(~np.isfinite(hist.J) | (hist.aep_loss < tight))  # a design beyond the bound is never finite


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("edit, message", [
    ("aep_loss_max = 0.7", "tune.dlc.aep_loss_max must be a number in (0, 0.5]"),
    ("train_seeds = 0", "tune.dlc.train_seeds must be an integer in [1, 100]"),
    ("holdout_seeds = 1", "tune.dlc.holdout_seeds must be an integer in [2, 100]"),
    ("del_weights = {blade_root = 1.0}", "tune.dlc.del_weights: unknown channel 'blade_root'"),
    ("del_weights = {tower_base_moment = -1.0}", "tune.dlc.del_weights.tower_base_moment must be a number in [0, 1000]"),
    ("del_gradient = \"dirlik\"", "tune.dlc.del_gradient must be one of ['rainflow', 'narrowband']"),
    ("overspeed_max = 1.5", "tune.dlc.overspeed_max must be a number in (0, 1]"),
    ("horizon_len = 100", "unknown key(s) tune.dlc.['horizon_len']"),
])
def test_a_bad_tune_dlc_field_gives_a_one_line_error_naming_it(tmp_path, edit, message):
    f = tmp_path / "s.toml"
    key = edit.split("=")[0].strip()
    lines = [ln for ln in SMALL.split("[tune.dlc]")[1].strip().splitlines() if ln.split("=")[0].strip() != key]
    f.write_text(SMALL.split("[tune.dlc]")[0] + "[tune.dlc]\n" + "\n".join(lines + [edit]) + "\n")
    with pytest.raises(ValueError) as e:
        st.load_study(f)
    assert message in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("old, new, message", [
    ('methods = ["gradient"]', 'methods = ["gradient", "random"]', 'tune.methods must be ["gradient"]'),
    ("holdout_seeds = 2", "holdout_seeds = 2\nsettle_s = 40", "tune.dlc.settle_s (40 s) must be below"),
    ("[dlc]\nbins = {low = 10, high = 14, step = 4}\nseeds = 2\nturbulence = \"B\"\nturbine_class = \"I\"\n",
     "[inputs]\nturbulence = \"B\"\n", "add a [dlc] table"),
])
def test_an_inconsistent_tune_dlc_gives_a_one_line_error(tmp_path, old, new, message):
    f = tmp_path / "s.toml"
    f.write_text(SMALL.replace(old, new))
    s = st.load_study(f)
    with pytest.raises(ValueError) as e:
        check_dlc_tune(s, s.tune)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_jaxwind_tune_reports_a_bad_tune_dlc_in_one_line(tmp_path, capsys):
    from jaxwind.cli import main

    f = tmp_path / "s.toml"
    f.write_text(SMALL.replace("train_seeds = 1", "train_seeds = 1.5"))
    rc = main(["tune", str(f), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "tune.dlc.train_seeds must be an integer in [1, 100], got 1.5" in err and "\n" not in err
