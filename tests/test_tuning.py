"""Gradient tuning end to end on a tiny problem."""

import json

import numpy as np
import pytest

from jaxwind import montecarlo as mc
from jaxwind.tuning import TuneSpec, parse_tune, risk, tune

STUDY = """
[study]
samples = 4
duration_s = 8
eval_start_s = 2
seed = 5
[[controllers]]
kind = "adaptive-pid"
[inputs]
wind_speed = {dist = "uniform", low = 15, high = 20}
turbulence = "B"
fault_kind = {dist = "choice", values = ["none", "HL"]}
fault_onset_s = 3
[tune]
iterations = 3
learning_rate = 0.2
train_samples = 4
holdout_samples = 4
"""


def test_tune_runs_descends_and_evaluates_on_held_out_samples(tmp_path):
    f = tmp_path / "t.toml"
    f.write_text(STUDY)
    study = mc.load_study(f)
    spec = parse_tune(mc.tomllib.loads(STUDY))
    res = tune(study, spec, tmp_path / "o", progress=False)
    h = res["history"]
    assert len(h) == 4 and np.all(np.isfinite(h.risk))
    # iteration 0 is the defaults: the C1 and C2 terms are 1 each (normalised by the defaults), and
    # the soft tail of C3 is at least its mean (Jensen): risk >= 1 + w2 + w3
    assert h.risk.iloc[0] >= 1 + spec.w_c2 + spec.w_c3 - 1e-6
    assert h.risk.min() <= h.risk.iloc[0]
    ev = res["evaluation"].set_index("controller")
    assert list(ev.index) == ["defaults", "gradient-tuned", "random-search", "mfo-pid", "ibc"]
    assert ev.loc["defaults", "risk"] >= 1 + spec.w_c2 + spec.w_c3 - 1e-6
    assert np.isfinite(ev.risk).all() and (ev.flagged == 0).all()
    saved = json.loads((tmp_path / "o" / "tuned.json").read_text())
    assert set(saved["tuned"]) == {"lam", "sigma0", "sigma1"} and all(v > 0 for v in saved["tuned"].values())
    assert (tmp_path / "o" / "tune_convergence.png").exists()


def test_risk_tail_term_interpolates_mean_and_max():
    import jax.numpy as jnp

    c3 = jnp.array([1.0, 2.0, 6.0])
    m = {"C1": jnp.ones(3), "C2": jnp.ones(3), "C3": c3}
    ref = {"C1": 1.0, "C2": 1.0, "C3": 1.0}
    lo = float(risk(m, ref, TuneSpec(tail_beta=1e-4, w_c2=0.0))) - 1.0
    hi = float(risk(m, ref, TuneSpec(tail_beta=200.0, w_c2=0.0))) - 1.0
    assert lo == pytest.approx(3.0, rel=1e-3) and hi == pytest.approx(6.0, rel=1e-2)


@pytest.mark.parametrize("section, match", [
    ({"parameters": ["kp"]}, "tune.parameters"),
    ({"iterations": 0}, "tune.iterations"),
    ({"learning_rate": -1.0}, "tune.learning_rate"),
    ({"lr": 0.1}, "unknown key"),
])
def test_bad_tune_sections(section, match):
    with pytest.raises(ValueError, match=match):
        parse_tune({"tune": section})
