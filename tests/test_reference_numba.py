"""The fused Numba kernel (jaxwind.reference.simulate_numba, the engine benchmark's second baseline)
against the NumPy reference it re-implements: the same model, options and returned values."""

import subprocess
import sys

import numpy as np
import pytest

numba = pytest.importorskip("numba")

import jaxwind as jw  # noqa: E402
from jaxwind import reference  # noqa: E402
from jaxwind.reference import simulate_numba, simulate_numpy  # noqa: E402

# the states' magnitudes (wr, wg, theta, xt, vt, tg, beta, dbeta): the absolute floor of the comparison
SCALE = np.array([1, 100, 1e-3, 0.1, 0.1, 3e4, 10, 1.0])[:, None]
N_STEPS = 2000
RTOL = 1e-10


@pytest.fixture(scope="module")
def start():
    """Five turbines at their operating points, two below rated (about 12.75 m/s), then a wind step at
    t = 0 that takes two of them up into full load and one down out of it; and five in full load
    (14-24 m/s, trimmed at rated speed) for the full-load torque law alone."""
    p = jw.default_params()
    v0 = np.array([10.0, 11.5, 14.0, 18.0, 24.0])
    trim = jw.operating_point(p, v0)
    v1 = np.array([16.0, 15.0, 11.0, 21.0, 20.0])
    # 14-24 m/s as in the benchmark: at 13 m/s the raw-speed loop rides the pitch-rate limit, whose
    # switches lift the rounding differences (b*b*b here, pow(b, 3) in NumPy) to about 1e-11
    full_v0 = np.array([14.0, 16.0, 19.0, 22.0, 24.0])
    full_v1 = np.array([15.5, 15.0, 21.0, 20.0, 23.0])
    return (np.array(trim.state), v1, np.array(trim.full_load),
            np.array(jw.trim_rated(p, full_v0).state), full_v1)


def _agree(a, b):
    x_np, c1_np, c3_np, pg_np = a
    x_nb, c1_nb, c3_nb, pg_nb = b
    assert x_nb.shape == x_np.shape and pg_nb.shape == pg_np.shape == (N_STEPS,)
    np.testing.assert_allclose(x_nb, x_np, rtol=RTOL, atol=RTOL * SCALE.max())
    assert np.max(np.abs(x_nb - x_np) / SCALE) < RTOL
    np.testing.assert_allclose(c1_nb, c1_np, rtol=RTOL)
    np.testing.assert_allclose(c3_nb, c3_np, rtol=RTOL)
    np.testing.assert_allclose(pg_nb, pg_np, rtol=RTOL)


CASES = {
    # the paper's loop: raw speed into the IBC and the constant-power law, full load only
    "raw": dict(),
    "pitch filter": dict(pitch_filter_hz=1.0),
    "both filters": dict(pitch_filter_hz=1.0, torque_filter_hz=2.0),
    # the benchmark's case: both speeds filtered, the torque controller's regions
    "filters, regions": dict(pitch_filter_hz=1.0, torque_filter_hz=1.0, regions=True),
    "raw, regions": dict(regions=True),
    "fixed pitch, regions": dict(fixed_pitch=np.array([0.0, 0.0, 5.0, 12.0, 18.0]), torque_filter_hz=1.0,
                                 regions=True),
    "gains, integral": dict(kp=np.array([2.0, 3.0, 4.0, 5.0, 6.0]), ki=0.7, integral0=np.full(5, 8.0),
                            pitch_filter_hz=0.5),
}


@pytest.mark.parametrize("name", list(CASES))
def test_numba_kernel_matches_numpy(start, name):
    x_part, v_part, full0, x_full, v_full = start
    kw = dict(CASES[name])
    if kw.get("regions"):
        x0, wind = x_part, v_part
        kw["full_load0"] = full0
    else:  # the constant-power law alone is the full-load loop
        x0, wind = x_full, v_full
    ref = simulate_numpy(x0, wind, N_STEPS, **kw)
    out = simulate_numba(x0, wind, N_STEPS, **kw)
    _agree(ref, out)
    # the run did something: the wind step moved the pitch (or the rotor, under a fixed pitch)
    moved = np.abs(out[0] - x0) / SCALE
    assert np.all(moved[0 if "fixed_pitch" in kw else 6] > 1e-3)
    if name == "filters, regions":  # two turbines up into full load (pitching), one down to the floor
        np.testing.assert_array_equal(full0, [False, False, True, True, True])
        assert np.all(out[0][6, :2] > 1.0) and out[0][6, 2] == reference.BETA_MIN


def test_serial_and_parallel_kernels_agree_bitwise_and_compile_once(start):
    x0, v1, full0, _, _ = start
    kw = dict(pitch_filter_hz=1.0, torque_filter_hz=1.0, regions=True, full_load0=full0)
    a = simulate_numba(x0, v1, 500, parallel=True, **kw)
    b = simulate_numba(x0, v1, 500, parallel=False, **kw)
    for u, w in zip(a, b):
        np.testing.assert_array_equal(u, w)
    # scalar and per-turbine arguments, read-only inputs: the same compiled signature, no recompilation
    x_ro = x0.copy()
    x_ro.flags.writeable = False
    simulate_numba(x_ro, 18.0, 10, kp=np.full(x0.shape[1], 4.0), fixed_pitch=3.0)
    for kernel in (reference._nb_kernel_parallel, reference._nb_kernel_serial):
        assert len(kernel.signatures) == 1


def test_single_turbine(start):
    _, _, _, x0, v1 = start
    one = simulate_numba(x0[:, 3:4], v1[3], 300)
    ref = simulate_numpy(x0[:, 3:4], v1[3], 300)
    for u, w in zip(one, ref):
        np.testing.assert_allclose(u, w, rtol=RTOL, atol=1e-12)


def test_missing_numba_names_the_install(monkeypatch):
    monkeypatch.setattr(reference, "_NUMBA_READY", False)
    monkeypatch.setitem(sys.modules, "numba", None)
    with pytest.raises(ImportError, match="pip install numba"):
        simulate_numba(np.zeros((8, 1)), 15.0, 1)


def test_package_imports_without_numba():
    code = ("import sys; sys.modules['numba'] = None; import jaxwind.reference as r; "
            "assert callable(r.simulate_numba); print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
