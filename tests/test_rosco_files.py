"""ROSCO's own files as ROSCO runs them: every shipped DISCON in a float32 study (the estimator's
state in the run's dtype), the example schedules whose PC_GS_KP turns positive at high pitch, the
sign check where the turbine operates, and a dtype leak inside the engine as an internal error
caught before the study's folder is written."""

import json
import math
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxwind as jw
from jaxwind import cli, registry
from jaxwind.rosco import ROSCOPitch, read_discon, rosco_controller
from jaxwind.simulation import EngineDtypeError, check_dtypes
from jaxwind.trim import full_load_speed_loop, operating_pitch_range

jax.config.update("jax_enable_x64", True)

DATA = Path(__file__).parent / "data" / "rosco"
NREL = DATA / "NREL-5MW" / "DISCON.IN"
# excerpts of ROSCO's example files (v2.10.3): their gain-schedule lines, verbatim (source in each header)
EXAMPLES = sorted((DATA / "schedules").glob("*.IN"))
SCHEDULE = ("PC_GS_n", "PC_GS_angles", "PC_GS_KP", "PC_GS_KI")


def with_schedule(tmp_path, angles, kp, ki, name="DISCON.IN") -> Path:
    """ROSCO's NREL-5MW DISCON (and its Cp file) with the gain schedule replaced."""
    values = {"PC_GS_n": str(len(angles)), "PC_GS_angles": " ".join(f"{x:.6g}" for x in angles),
              "PC_GS_KP": " ".join(f"{x:.6e}" for x in kp), "PC_GS_KI": " ".join(f"{x:.6e}" for x in ki)}
    lines = []
    for line in NREL.read_text(encoding="latin-1").splitlines():
        if "!" in line and not line.lstrip().startswith("!"):
            rest = line.split("!", 1)[1]
            if rest.split() and rest.split()[0] in values:
                line = f"{values.pop(rest.split()[0])}   ! {rest}"
        lines.append(line)
    assert not values
    shutil.copy(NREL.parent / "Cp_Ct_Cq.NREL5MW.txt", tmp_path / "Cp_Ct_Cq.NREL5MW.txt")
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path


def nrel_with_positive_tail(tmp_path, name="DISCON.IN") -> Path:
    """NREL-5MW's schedule, positive from 26 deg on: beyond the 22.8 deg the turbine trims to at its
    25 m/s cut-out (a file written here with the property of ROSCO's examples)."""
    d = read_discon(NREL)
    angles, kp, ki = (list(map(float, d[k])) for k in ("PC_GS_angles", "PC_GS_KP", "PC_GS_KI"))
    tail = [math.radians(a) for a in (26.0, 30.0, 35.0)]
    return with_schedule(tmp_path, angles + tail, kp + [1e-3, 3e-3, 6e-3], ki + [-1e-4, 2e-4, 5e-4], name)


# ---- ROSCO's example schedules -------------------------------------------------------------
@pytest.mark.parametrize("example", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_each_rosco_example_schedule_is_read_and_interpolated_as_rosco_does(tmp_path, example):
    d = read_discon(example)
    angles, kp, ki = (np.asarray(d[k], float) for k in ("PC_GS_angles", "PC_GS_KP", "PC_GS_KI"))
    assert kp[0] < 0 < kp[-1]  # the property: negative at rated, positive at high pitch
    ctrl = ROSCOPitch.from_discon(with_schedule(tmp_path, angles, kp, ki))
    # the positive tail runs as is: KP(beta) is ROSCO's interp1d of the file, held at the ends
    beta = np.array([angles[0] - 0.05, 0.5 * (angles[-2] + angles[-1]), angles[-1] + 0.1])
    got_kp, got_ki = (np.asarray(g) for g in ctrl._gains(jax.numpy.asarray(beta)))
    np.testing.assert_allclose(got_kp, np.interp(beta, angles, kp), rtol=1e-12)
    np.testing.assert_allclose(got_ki, np.interp(beta, angles, ki), rtol=1e-12)
    assert got_kp[-1] == pytest.approx(kp[-1]) and got_kp[-1] > 0


def test_a_positive_tail_beyond_the_operating_range_runs_and_metrics_say_so(tmp_path, capsys):
    path = nrel_with_positive_tail(tmp_path)
    lo, hi, v_hi = operating_pitch_range(registry.turbine("nrel5mw"))
    assert hi < 26.0 and v_hi == 25.0
    out = tmp_path / "run"
    rc = cli.main(["simulate", "--controller", "rosco", "--discon", str(path), "--turbine", "nrel5mw",
                   "--wind-speed", "16", "--duration", "2", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    note = m["pitch_controller"]["gain_schedule_note"]
    assert "positive from 26 deg" in note and "run as ROSCO runs it" in note
    assert any("run as ROSCO runs it" in w for w in m["warnings"])


def test_a_gain_of_the_wrong_sign_where_the_turbine_operates_is_refused():
    base = rosco_controller(NREL)
    p = registry.turbine("nrel5mw")
    angles = [math.radians(a) for a in (0.0, 5.0, 10.0, 22.0)]
    # KP > 0 from 10 deg, stronger than the aerodynamic damping there: the loop is undamped
    bad = rosco_controller(NREL, {"gs_angles_rad": angles, "gs_kp_s": [-0.02, -0.01, 0.01, 0.01],
                                  "gs_ki": [-0.008, -0.005, -0.004, -0.003]})
    with pytest.raises(ValueError, match=r"PC_GS_KP = [0-9.]+ at .* deg \(the full-load trim at .* m/s\), inside the "
                                         r"pitch range where the turbine operates .* undamped"):
        jw.simulation.bind(bad, p)
    bad_ki = rosco_controller(NREL, {"gs_angles_rad": angles, "gs_kp_s": [-0.02, -0.01, -0.008, -0.006],
                                     "gs_ki": [-0.008, -0.005, 0.001, 0.001]})
    with pytest.raises(ValueError, match=r"PC_GS_KI = .* inside the pitch range where the turbine operates.*wrong way"):
        jw.simulation.bind(bad_ki, p)
    # positive but weaker than the aerodynamic damping (as ROSCO tunes its IEA-15 file near cut-out): runs
    wind, a, b = full_load_speed_loop(p, [15.0, 22.0])
    limit = float(np.min(a / (b * float(p.drivetrain.gear_ratio))))
    assert limit > 0
    ok = rosco_controller(NREL, {"gs_angles_rad": angles, "gs_kp_s": [-0.02, -0.01, 0.5 * limit, 0.5 * limit],
                                 "gs_ki": [-0.008, -0.005, -0.004, -0.003]})
    bound = jw.simulation.bind(ok, p)
    assert "run as ROSCO runs it" in bound.gain_schedule_note
    assert jw.simulation.bind(base, p).gain_schedule_note == ""  # every gain negative: nothing to say


def test_a_schedule_positive_at_its_start_is_refused_without_a_turbine(tmp_path):
    d = read_discon(NREL)
    angles, kp, ki = (np.asarray(d[k], float) for k in ("PC_GS_angles", "PC_GS_KP", "PC_GS_KI"))
    with pytest.raises(ValueError, match=r"positive gains at the first PC_GS_angles entry .*flip their sign"):
        ROSCOPitch.from_discon(with_schedule(tmp_path, angles, -kp, ki))


# ---- float32 -----------------------------------------------------------------------------
def _study(tmp_path, discon, name="r32"):
    toml = tmp_path / f"{name}.toml"
    toml.write_text(f"""
[study]
name = "{name}"
samples = 2
chunk_size = 2
duration_s = 1
seed = 3
dtype = "float32"

[[controllers]]
kind = "rosco"
discon = "{discon}"

[turbine]
base = "nrel5mw"
""")
    return toml


def shipped_discons(tmp_path):
    """The DISCONs shipped with the tests: ROSCO's NREL-5MW file (extended Kalman filter, peak
    shaving, set-point smoothing) and the one with a positive tail."""
    return [NREL, nrel_with_positive_tail(tmp_path, "DISCON_tail.IN")]


def test_every_shipped_discon_runs_in_a_float32_study(tmp_path, capsys):
    for i, discon in enumerate(shipped_discons(tmp_path)):
        out = tmp_path / f"out{i}"
        rc = cli.main(["mc", str(_study(tmp_path, discon, f"r32_{i}")), "--out", str(out), "--no-progress"])
        assert rc == 0, capsys.readouterr().err
        res = __import__("pandas").read_parquet(out / "results.parquet")
        assert len(res) == 2 and np.isfinite(res["C1"]).all()


def test_the_rosco_loops_keep_a_float32_state():
    from jaxwind.rosco import ROSCOTorque

    p = registry.turbine("nrel5mw")
    for tq in (jw.TorqueController(), ROSCOTorque.from_discon(NREL)):
        check_dtypes(rosco_controller(NREL), tq, p, "float32", 0.01, 16.0)  # raises on a float64 leak


def test_a_dtype_leak_in_the_engine_is_an_internal_error_before_anything_is_written(tmp_path, monkeypatch, capsys):
    import jaxwind.rosco as rosco

    monkeypatch.setattr(rosco, "_EPS", np.float64(np.finfo(np.float64).eps))  # a strongly typed float64 constant
    with pytest.raises(EngineDtypeError, match=r"ROSCOPitch returns its state in another dtype .*wind_estimate"):
        check_dtypes(rosco_controller(NREL), jw.TorqueController(), registry.turbine("nrel5mw"), "float32", 0.01, 16.0)
    out = tmp_path / "out"
    rc = cli.main(["mc", str(_study(tmp_path, NREL)), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 70 and "internal error: EngineDtypeError" in err and "bug in jaxwind" in err
    assert not out.exists() or not any(out.iterdir()), sorted(p.name for p in out.iterdir())
