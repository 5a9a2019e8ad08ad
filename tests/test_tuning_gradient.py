"""The gradient method's own checks (issue 34): the gradient check against central differences, the
signal-to-noise rule that sizes the training batch, the multi-start's quasi-random designs, the
backward pass's cost from several timed calls, and the ask/tell step rules."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import qmc

from jaxwind.tuning import (GradientSteps, TuneSpec, backward_cost, check_gradient, cosine, gradient_snr,
                            minimize_gradient_lockstep, next_batch_size, parse_tune, quasi_random_starts)
from jaxwind.tuning import gradient as gradient_module
from jaxwind.tuning.problem import fault_ends_s

from test_tune_smoothing import small_case  # the same small float64 IBC study


def test_the_standard_error_from_one_batch_is_the_spread_of_the_batch_mean():
    """``gradient_snr``'s noise is the standard error of the mean gradient: over many batches of
    per-turbine gradients, the spread of the batch means equals it (to sampling error), and the SNR
    reads the true one; pure noise reads near zero."""
    rng = np.random.default_rng(0)
    sigma, n, d = np.array([1.0, 2.0, 0.5]), 16, 3
    se_true = np.linalg.norm(sigma) / np.sqrt(n)
    for mu in (np.array([3.0, -1.0, 2.0]), np.array([0.3, -0.1, 0.2]), np.zeros(3)):
        means, snr2 = [], []
        for _ in range(4000):
            G = mu + sigma * rng.standard_normal((n, d))
            means.append(G.mean(axis=0))
            snr2.append(gradient_snr(G) ** 2)
        assert np.linalg.norm(np.std(means, axis=0)) == pytest.approx(se_true, rel=0.05)  # the true noise
        # the squared SNR is unbiased where it is not clipped at zero (the large signal), and pure noise reads ~0
        true2 = (np.linalg.norm(mu) / se_true) ** 2
        if true2 > 10:
            assert np.mean(snr2) == pytest.approx(true2, rel=0.1)
        else:  # a weak signal is not read as a strong one (without the - 1: about true2 + 1)
            assert np.median(snr2) <= true2 + 0.5
    assert np.median(snr2) < 0.5  # mu = 0: no signal
    assert gradient_snr(np.ones((1, 3))) == 0.0  # one turbine: no estimate of the noise
    G = 1.0 + sigma * rng.standard_normal((8, d))
    G[3] = np.nan  # a non-finite turbine is left out
    assert gradient_snr(G) == pytest.approx(gradient_snr(np.delete(G, 3, axis=0)))


def test_the_snr_rule_grows_the_batch_on_a_noisy_objective_and_not_on_a_clean_one():
    rng = np.random.default_rng(1)
    mu, d, snr_min, n_max = np.array([0.2, 0.2]), 2, 2.0, 4096
    true_snr = lambda n, sigma: np.linalg.norm(mu) * np.sqrt(n) / (sigma * np.sqrt(d))  # noqa: E731

    def sized(sigma, n=8):
        while True:
            snr = gradient_snr(mu + sigma * rng.standard_normal((n, d)))
            nxt = next_batch_size(n, snr, snr_min, n_max)
            if nxt == n:
                return n, snr
            assert nxt == 2 * n  # doubles
            n = nxt

    n_clean, snr_clean = sized(0.001)
    assert n_clean == 8 and snr_clean >= snr_min
    for seed in range(5):
        n_noisy, snr_noisy = sized(1.0)
        # the true SNR reaches 2 at n = 200: the batch grew to where it is at least 1, and the estimate passed
        assert n_noisy >= 64 and true_snr(n_noisy, 1.0) >= 1.0 and snr_noisy >= snr_min
    assert next_batch_size(64, 0.1, 2.0, 64) == 64  # never beyond the largest batch
    assert next_batch_size(40, 0.1, 2.0, 64) == 64
    assert next_batch_size(8, 0.1, 0.0, 64) == 8  # snr_min = 0: the rule is off


def test_backward_cost_is_the_ratio_of_medians_of_interleaved_calls_after_compilation():
    now = [0.0]
    clock = lambda: now[0]  # noqa: E731  a clock the calls advance
    seq = iter([50.0, 80.0] + [1.0, 3.0, 1.0, 3.2, 9.0, 2.9, 1.1, 3.0, 1.0, 30.0])  # compile, then 5 pairs

    def call():
        now[0] += next(seq)

    out = backward_cost(call, call, calls=5, clock=clock)
    np.testing.assert_allclose(out["forward_times_s"], [1.0, 1.0, 9.0, 1.1, 1.0], atol=1e-9)
    np.testing.assert_allclose(out["gradient_times_s"], [3.0, 3.2, 2.9, 3.0, 30.0], atol=1e-9)
    assert out["c_b"] == pytest.approx(3.0 / 1.0 - 1.0)  # the compile calls and the outliers do not count
    with pytest.raises(ValueError, match="calls must be >= 5"):
        backward_cost(call, call, calls=3)


def test_quasi_random_starts_cover_the_box_with_the_start_first():
    lo, hi, x0 = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 3.0, 2.5]), np.array([0.1, 1.0, 2.2])
    X = quasi_random_starts(x0, lo, hi, 16, seed=3)
    assert X.shape == (16, 3)
    np.testing.assert_array_equal(X[0], x0)
    assert ((X >= lo) & (X <= hi)).all() and len(np.unique(X, axis=0)) == 16
    u = (X[1:] - lo) / (hi - lo)
    rand = np.random.default_rng(3).uniform(size=u.shape)
    assert qmc.discrepancy(u) < qmc.discrepancy(rand)  # more even than uniform draws
    np.testing.assert_array_equal(quasi_random_starts(x0, lo, hi, 1), x0[None])


def test_gradient_steps_ask_tell_reach_the_optimum_and_revisit_the_incumbent():
    target = np.array([0.7, -0.4])
    lo, hi = np.full(2, -3.0), np.full(2, 3.0)
    f = lambda x: float(np.sum((x - target) ** 2))  # noqa: E731
    for rule in ("trust-region", "adam"):
        opt = GradientSteps(np.zeros(2), lo, hi, rule=rule, learning_rate=0.1)
        for _ in range(200):
            x = opt.ask()
            opt.tell(x, [f(x[0])], (2 * (x - target)))
        assert f(opt.inc_x[0]) < 1e-4, rule
    # the driver is the ask/tell loop: the same records
    vg = lambda X, s: (np.sum((X - target) ** 2, axis=1), 2 * (X - target))  # noqa: E731
    recs = minimize_gradient_lockstep(vg, np.zeros(2), lo, hi, 12)
    opt = GradientSteps(np.zeros(2), lo, hi)
    for q in recs:
        x = opt.ask()
        np.testing.assert_array_equal(x[0], q["x"])
        opt.tell(x, *vg(x, 0))
    # after a change of objective (a larger batch) the incumbent is asked again and its new value accepted
    inc = opt.inc_x.copy()
    opt.new_stage()
    opt.revisit()
    x = opt.ask()
    np.testing.assert_array_equal(x, inc)
    accepted, *_ = opt.tell(x, [f(x[0]) + 10.0], 2 * (x - target))
    assert accepted[0] and opt.inc_f[0] == pytest.approx(f(x[0]) + 10.0)


def test_the_gradient_check_matches_central_differences_and_picks_a_passing_precision(tmp_path, monkeypatch):
    study, rows, names, x0, spec = small_case(tmp_path)
    rows = rows[:2]
    choice, table = check_gradient(study, rows, study.controllers[0], 6.0, spec, names, x0 + 0.2, x0,
                                   ["float64"], [None, 2.0], 0.8)
    # float64, full gradient: the central differences (step 0.05 log units) agree closely
    assert table[0]["segment_s"] is None and table[0]["cosine"] > 0.99
    assert choice["passed"] and choice["gradient_dtype"] == "float64" and choice["segment_s"] is None
    assert len(table) == 1  # the first passing candidate ends the check
    assert choice["fd_runs"] == (2 * len(names) + 1) * len(rows)
    # a precision whose gradient points elsewhere fails, and the next that passes is chosen: float32's
    # gradients (every segment length asked for) made to point against the differences found above
    real, fd = gradient_module.segment_gradients, np.asarray(choice["fd"])

    def wrong_in_float32(*a, **kw):
        return -np.repeat(fd[None], len(a[9]), axis=0) if a[8] == "float32" else real(*a, **kw)

    monkeypatch.setattr(gradient_module, "segment_gradients", wrong_in_float32)
    choice, table = check_gradient(study, rows, study.controllers[0], 6.0, spec, names, x0 + 0.2, x0,
                                   ["float32", "float64"], [None, 2.0], 0.8)
    assert [r["gradient_dtype"] for r in table] == ["float32", "float32", "float64"]
    assert [r["segment_s"] for r in table] == [None, 2.0, None]
    assert not any(r["passed"] for r in table[:2])  # float32 (reversed): the full and the 2 s segment gradient fail
    assert all(r["cosine"] == pytest.approx(-1.0) for r in table[:2])  # each measured against the differences
    assert choice["gradient_dtype"] == "float64" and choice["passed"] and choice["segment_s"] is None
    np.testing.assert_allclose(choice["fd"], fd, rtol=1e-12)  # the same differences again
    assert cosine([1.0, 0.0], [0.0, 0.0]) == 0.0


def test_fault_ends_are_onset_plus_duration_for_the_faults_present():
    import pandas as pd

    rows = pd.DataFrame({"fault_kind": ["none", "HL", "PW"], "fault_onset_s": [100.0, 100.0, 300.0],
                         "fault_duration_s": [500.0, 150.0, 200.0]})
    np.testing.assert_allclose(fault_ends_s(rows), [0.0, 250.0, 500.0])
    rows["bias_onset_s"] = [50.0, 50.0, 50.0]
    rows["bias_duration_s"] = [700.0, 10.0, 10.0]
    np.testing.assert_allclose(fault_ends_s(rows), [750.0, 250.0, 500.0])


@pytest.mark.parametrize("section, match", [
    ({"starts": 0}, r"tune.starts must be an integer in \[1, 256\]"),
    ({"gradcheck_cosine": 1.5}, r"tune.gradcheck_cosine must be a number in \[-1, 1\]"),
    ({"snr_min": -1.0}, r"tune.snr_min must be a number in \[0, 1e6\]"),
    ({"batch_min": 0}, r"tune.batch_min must be an integer"),
    ({"cost_calls": 3}, r"tune.cost_calls must be an integer in \[5, 100\]"),
    ({"gradient_check": "yes"}, "tune.gradient_check must be true or false"),
    ({"gradcheck_turbines": 2.5}, "tune.gradcheck_turbines must be an integer"),
])
def test_bad_gradient_fields(section, match):
    with pytest.raises(ValueError, match=match):
        parse_tune({"tune": section})
    assert TuneSpec().starts == 8 and TuneSpec().snr_min == 2.0 and TuneSpec().gradcheck_cosine == 0.8
