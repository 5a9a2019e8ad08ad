"""The tools of the control-direction study: the IBC with the reversed sign and the pitch drive's polarity fault."""

import numpy as np
import pytest

import jaxwind as jw
from jaxwind.plant import Measurements


def test_the_reversed_ibc_is_the_ibc_of_the_mirrored_speed_error():
    p = jw.default_params()
    rated = float(p.generator.rated_gen_speed)
    fwd, rev = jw.IBC.paper(), jw.IBC.paper(direction=-1)
    speeds = rated + np.array([3.0, -2.0, 5.0, 0.5, -4.0])
    z = np.zeros(1)
    from types import SimpleNamespace

    tr = SimpleNamespace(pitch_deg=np.array([12.0]), state=SimpleNamespace(gen_speed=np.array([rated])))
    sf, sr = fwd.init(tr, p), rev.init(tr, p)
    for w in speeds:
        m_rev = Measurements(z, np.array([w]), z, z, z, z, z)
        m_fwd = Measurements(z, np.array([2 * rated - w]), z, z, z, z, z)
        sf, out_f, _ = fwd.step(sf, m_fwd, p, 0.01)
        sr, out_r, _ = rev.step(sr, m_rev, p, 0.01)
        np.testing.assert_array_equal(np.asarray(out_r), np.asarray(out_f))
    with pytest.raises(ValueError, match="controller field direction must be 1 or -1"):
        jw.IBC(direction=0).validate()


def test_the_pitch_drive_polarity_fault_mirrors_the_command_about_its_pivot_inside_its_window():
    from jaxwind.faults import faults_from_columns

    f = faults_from_columns({"pitch_drive_polarity": np.array([-1.0]), "pitch_drive_polarity_pivot_deg": np.array([14.0]),
                             "pitch_drive_polarity_onset_s": np.array([5.0]),
                             "pitch_drive_polarity_duration_s": np.array([5.0])}, 1)
    cfg = jw.SimConfig(duration_s=20.0, record_every_s=0.01, noise=False, dtype="float64")
    tr = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), faults=f, config=cfg).trajectory(0)
    t = tr.time_s.to_numpy()
    inside = (t >= 5.0 - 1e-9) & (t <= 10.0 + 1e-9)
    want = np.where(inside, 28.0 - tr.pitch_ref_deg.to_numpy(), tr.pitch_ref_deg.to_numpy())
    np.testing.assert_allclose(tr.pitch_cmd_deg.to_numpy(), want, atol=1e-9)
    assert inside.any() and np.abs(tr.pitch_ref_deg.to_numpy()[inside] - 14.0).max() > 0.1  # the mirror shows
    with pytest.raises(ValueError):
        faults_from_columns({"pitch_drive_polarity": np.array([-2.0])}, 1)  # outside [-1, 1]
