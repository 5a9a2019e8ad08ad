"""Gradients through the simulator, Sobol indices, and design sweeps."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jaxwind as jw
from jaxwind import study as st
from jaxwind import sensitivity as sens
from jaxwind.controllers import AdaptivePID
from jaxwind.simulation import prepare, traced_criteria

NAMES = ("lam", "sigma0", "sigma1")


def _loss_factory(prep, base):
    def loss(logv):
        c = dataclasses.replace(base, **{n: jnp.exp(logv[i]) for i, n in enumerate(NAMES)})
        m = traced_criteria(c, prep)
        return 100 * jnp.mean(m["C1"]) + 100 * jnp.mean(m["C2"]) + jnp.mean(m["C3"]) / 1e5
    return loss


@pytest.fixture(scope="module")
def problem():
    n = 4
    base = AdaptivePID()
    wind = jw.turbulent_wind(np.linspace(15, 20, n), turbulence="B")
    faults = jw.stack_faults([jw.make_faults([{"kind": k, "start_s": 4, "end_s": 9}], bias_deg=1.0,
                                             bias_window=(6, 12)) for k in ("none", "PW", "HL", "HAC")])
    params = jw.replace_params(jw.default_params(), {"pitch.rate_max_deg": 3.0})  # the rate limit binds
    return base, wind, faults, params


def test_gradient_matches_central_differences_and_checkpointing(problem):
    """Also: finite through the pitch-rate saturation and the fault switches that this run has."""
    base, wind, faults, params = problem
    r = jw.simulate(base, wind, faults=faults, params=params, config=jw.SimConfig(duration_s=10.0, dtype="float64"))
    assert r.metrics["time_at_rate_limit_s"].max() > 0.1  # the rate limit really acts
    x0 = jnp.log(jnp.array([float(getattr(base, n)) for n in NAMES]))
    grads = {}
    for ck in (False, True):
        cfg = jw.SimConfig(duration_s=10.0, dtype="float64", checkpoint=ck)
        prep = prepare(base, wind, faults=faults, params=params, config=cfg)
        loss = _loss_factory(prep, base)
        vg = jax.jit(jax.value_and_grad(loss))
        grads[ck] = np.asarray(vg(x0)[1])
        if not ck:
            # the differences take the loss's values from the same compiled program (one compile less)
            fwd = lambda x: vg(x)[0]  # noqa: E731
            h = 1e-6
            fd = np.array([(fwd(x0.at[i].add(h)) - fwd(x0.at[i].add(-h))) / (2 * h) for i in range(3)])
    assert np.all(np.isfinite(grads[False]))
    np.testing.assert_allclose(grads[False], fd, rtol=5e-3, atol=1e-3 * np.abs(fd).max())
    np.testing.assert_allclose(grads[True], grads[False], rtol=1e-10)


def test_a_sweep_reuses_the_same_random_inputs_at_every_grid_point(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("""
[study]
samples = 3
chunk_size = 6
duration_s = 8
eval_start_s = 2
[[controllers]]
kind = "ibc"
[inputs]
wind_speed = {dist = "uniform", low = 15, high = 20}
fault_kind = {dist = "choice", values = ["none", "HL"]}
fault_onset_s = 3
[sweep]
kp = [2.0, 4.0, 6.0]
""")
    study = st.load_study(f)
    res = sens.run_sweep(study, tmp_path / "o", progress=False)
    assert res.grid_point.nunique() == 3 and len(res) == 9
    cols = ["base_sample", "wind_speed", "fault_kind", "wind_seed"]
    first = res[res.grid_point == 0][cols].reset_index(drop=True)
    for gp in (1, 2):
        pd.testing.assert_frame_equal(res[res.grid_point == gp][cols].reset_index(drop=True), first)
    c1 = res.pivot(index="base_sample", columns="kp", values="C1")
    assert c1.nunique(axis=1).min() == 3  # the design value changes every sample's result
    assert (tmp_path / "o" / "sweep.png").stat().st_size > 5000


def test_bad_sweep_sections():
    ibc = {"study": {"samples": 2}, "controllers": [{"kind": "ibc"}]}
    with pytest.raises(ValueError, match="sweep.lam is not a design value of ibc"):
        st.parse_study({**ibc, "sweep": {"lam": [0.5, 1.0]}})
    with pytest.raises(ValueError, match="needs low < high"):
        st.parse_study({**ibc, "sweep": {"kp": {"low": 3, "high": 1, "n": 3}}})
    apid = {"study": {"samples": 2}, "controllers": [{"kind": "adaptive-pid"}]}
    with pytest.raises(ValueError, match="one or two design values"):
        st.parse_study({**apid, "sweep": {"lam": [1, 2], "sigma0": [1, 2], "sigma1": [1, 2]}})


SOBOL_STUDY = """
[study]
samples = 1
chunk_size = 8
duration_s = 4
eval_start_s = 1
seed = 4
[[controllers]]
kind = "ibc"
[inputs]
wind_speed = {dist = "uniform", low = 15, high = 22}
fault_kind = {dist = "choice", values = ["none", "HL"]}
fault_onset_s = 1
[design]
kp = {dist = "uniform", low = 2, high = 6}
[loads]
enabled = false
[sobol]
base_samples = 8
figures = ["C1", "C2"]
"""


def test_a_sobol_run_grown_to_2n_reuses_its_chunks_and_equals_a_fresh_run_at_2n(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(SOBOL_STUDY)
    study = st.load_study(f)
    small = sens.run_sobol(study, tmp_path / "grown", progress=False)
    assert any("below min_base" in w for w in small.warnings)  # N = 8 says the indices mean little
    assert "below min_base" in (tmp_path / "grown" / "sobol_warnings.txt").read_text()
    chunks = tmp_path / "grown" / "sobol_run" / "chunks"
    before = {p.name: p.stat().st_mtime_ns for p in chunks.iterdir()}
    assert len(small.samples) == 8 * (3 + 2) and len(before) == 5
    grown = sens.run_sobol(study, tmp_path / "grown", base_samples=16, progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in chunks.iterdir()}
    assert len(after) == 10 and all(after[k] == v for k, v in before.items())  # nothing done twice
    fresh = sens.run_sobol(study, tmp_path / "fresh", base_samples=16, progress=False)
    pd.testing.assert_frame_equal(grown.table, fresh.table)
    pd.testing.assert_frame_equal(grown.samples, fresh.samples)
    assert set(fresh.table.input) == {"wind_speed", "fault_kind", "kp"}
    assert set(fresh.table.output) == {"C1", "C2", "diverged"}
