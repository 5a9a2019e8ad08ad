"""ROSCO's DISCON as ROSCO runs it (jaxwind.rosco): --set, the modes jaxwind refuses or ignores,
the sign of the gains, PC_MinPit, the wind-speed estimator, the NREL-5MW turbine and its
reference-speed check."""

import ast
import math
import shutil
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxwind as jw
from jaxwind import cli
from jaxwind.rosco import (ROSCOPitch, discon_values, notch_step, read_discon, replay, rosco_controller,
                           rosco_from_table)

jax.config.update("jax_enable_x64", True)

DATA = Path(__file__).parent / "data" / "rosco" / "NREL-5MW"
NREL = DATA / "DISCON.IN"


def edited(tmp_path, **changes) -> Path:
    """A copy of ROSCO's NREL-5MW DISCON (and its Cp file) with entries changed."""
    lines = []
    for line in NREL.read_text(encoding="latin-1").splitlines():
        if "!" in line and not line.lstrip().startswith("!"):
            rest = line.split("!", 1)[1]
            name = rest.split()[0]
            if name in changes:
                line = f"{changes.pop(name)!s:<20}! {rest}"
        lines.append(line)
    assert not changes, f"entries not in the file: {changes}"
    shutil.copy(DATA / "Cp_Ct_Cq.NREL5MW.txt", tmp_path / "Cp_Ct_Cq.NREL5MW.txt")
    path = tmp_path / "DISCON.IN"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path


# ---- --set and study tables ---------------------------------------------------------------
def test_set_overrides_apply_after_the_discon_is_read():
    base = rosco_controller(NREL)
    assert base.ref_gen_speed == pytest.approx(122.90967)
    c = rosco_controller(NREL, {"ref_gen_speed": 120.0, "corner_rad_s": 2.0, "ss_mode": 0})
    assert (c.ref_gen_speed, c.corner_rad_s, c.ss_mode) == (120.0, 2.0, 0)
    assert c.gs_kp_s == base.gs_kp_s  # the rest is the file's
    same = rosco_controller(None, {"discon": str(NREL), "ref_gen_speed": 120.0})
    assert same.ref_gen_speed == 120.0
    with pytest.raises(ValueError, match=r"unknown field 'ref_speed' of the rosco controller; allowed: \[.*'ref_gen_speed'"):
        rosco_controller(NREL, {"ref_speed": 1.0})
    with pytest.raises(ValueError, match="corner_rad_s must be a number"):
        rosco_controller(NREL, {"corner_rad_s": "fast"})
    with pytest.raises(ValueError, match="needs --discon DISCON.IN"):
        rosco_controller(None, {"ref_gen_speed": 120.0})


def test_the_command_line_applies_set_to_rosco(capsys):
    args = cli.build_parser().parse_args(["simulate", "--controller", "rosco", "--discon", str(NREL), "--set",
                                          "ref_gen_speed=121.5", "--set", "ss_pc_gain=0.1", "--out", "x"])
    c = cli._controller(args, jw.default_params(), jw.TorqueController(), 18.0)
    assert isinstance(c, ROSCOPitch) and (c.ref_gen_speed, c.ss_pc_gain) == (121.5, 0.1)
    rc = cli.main(["simulate", "--controller", "rosco", "--discon", str(NREL), "--set", "kp=1", "--out",
                   "/nonexistent-dir/x"])
    assert rc == 2 and "unknown field 'kp' of the rosco controller" in capsys.readouterr().err
    rc = cli.main(["simulate", "--controller", "ibc", "--rosco-ignore", "PS_Mode", "--out", "/nonexistent-dir/x"])
    assert rc == 2 and "--rosco-ignore applies to --controller rosco only" in capsys.readouterr().err


def test_a_study_table_takes_overrides_and_ignore_modes(tmp_path):
    path = edited(tmp_path, TD_Mode=1)
    table = {"kind": "rosco", "label": "r", "discon": str(path), "ignore_modes": ["TD_Mode"], "corner_rad_s": 3.0}
    with pytest.warns(RuntimeWarning, match="run without TD_Mode = 1"):
        values = rosco_from_table(ROSCOPitch, table, "controllers[0]")
    c = ROSCOPitch(**values)
    assert c.corner_rad_s == 3.0 and "TD_Mode = 1" in c.ignored_modes
    with pytest.raises(ValueError, match=r"controllers\[0\].discon: .*TD_Mode = 1 \(tower fore-aft damping\)"):
        rosco_from_table(ROSCOPitch, {**table, "ignore_modes": []}, "controllers[0]")


# ---- modes --------------------------------------------------------------------------------
def test_modes_jaxwind_does_not_model_are_refused_by_name(tmp_path):
    path = edited(tmp_path, TD_Mode=1, PRC_Mode=2, IPC_ControlMode=1, SD_Mode=1)
    with pytest.raises(ValueError) as err:
        ROSCOPitch.from_discon(path)
    msg = str(err.value)
    for text in ("IPC_ControlMode = 1 (individual pitch control", "TD_Mode = 1", "PRC_Mode = 2", "SD_Mode = 1",
                 "IPC_ControlMode = 0, TD_Mode = 0, PRC_Mode = 0, SD_Mode = 0", "--rosco-ignore"):
        assert text in msg
    with pytest.warns(RuntimeWarning, match="run without"):
        c = ROSCOPitch.from_discon(path, ignore_modes=["TD_Mode", "PRC_Mode", "IPC_ControlMode", "SD_Mode"])
    assert c.ignored_modes.count(" = ") == 4 and len(c.run_warnings) == 1
    assert c.derived_metrics({"flag_code": np.zeros(2)}, None)["rosco_ignored_modes"].tolist() == [4.0, 4.0]
    with pytest.raises(ValueError, match="ignore_modes names 'PS_Mod', not a ROSCO mode"):
        ROSCOPitch.from_discon(NREL, ignore_modes=["PS_Mod"])
    with pytest.raises(ValueError, match=r"ignore_modes names Fl_Mode, which is off \(Fl_Mode = 0\)"):
        ROSCOPitch.from_discon(NREL, ignore_modes=["Fl_Mode"])
    # a ported mode may be switched off by name, and that is recorded too
    with pytest.warns(RuntimeWarning):
        c = ROSCOPitch.from_discon(NREL, ignore_modes=["PS_Mode"])
    assert c.ps_mode == 0 and c.ss_mode == 1 and "PS_Mode = 1" in c.ignored_modes


def test_peak_shaving_without_the_kalman_filter_is_refused(tmp_path):
    with pytest.raises(ValueError, match="PS_Mode = 1 .* with WE_Mode = 0.*--rosco-ignore PS_Mode"):
        ROSCOPitch.from_discon(edited(tmp_path, WE_Mode=0))
    path = edited(tmp_path)
    (tmp_path / "Cp_Ct_Cq.NREL5MW.txt").unlink()
    with pytest.raises(ValueError, match="PerfFileName 'Cp_Ct_Cq.NREL5MW.txt': file .* does not exist"):
        ROSCOPitch.from_discon(path)


def test_positive_gains_are_refused_with_the_sign_convention(tmp_path):
    d = read_discon(NREL)
    kp = " ".join(f"{-k:.4e}" for k in d["PC_GS_KP"])
    with pytest.raises(ValueError, match=r"PC_GS_KP/PC_GS_KI hold positive gains .* PC_RefSpd - speed.*flip their sign"):
        ROSCOPitch.from_discon(edited(tmp_path, PC_GS_KP=kp))
    c = ROSCOPitch.from_discon(NREL)
    with pytest.raises(ValueError, match="gs_kp_s, gs_ki .* must be < 0 at the first PC_GS_angles entry"):
        rosco_controller(NREL, {"gs_ki": [1e-3] * len(c.gs_ki)})


# ---- the pitch loop -----------------------------------------------------------------------
def _replay_constant(ctrl, n, gen_speed, rotor_speed, torque, pitch0, wind0, dt=0.01):
    power = 0.944 * torque * gen_speed
    ones = np.ones(n)
    return replay(ctrl, gen_speed * ones, rotor_speed * ones, torque * ones, power * ones, wind_speed0=wind0,
                  pitch0_rad=pitch0, torque0=torque, power0=power, dt=dt)


def test_pc_minpit_clips_the_command_above_pc_finepit(tmp_path):
    c = rosco_controller(NREL, {"ss_mode": 0, "ps_mode": 0, "min_pitch_rad": 0.03})
    assert c.fine_pitch_rad == 0.0
    # below the reference the PI drives to PC_FinePit = 0; the command sent stops at PC_MinPit
    pitch, _ = _replay_constant(c, 500, 110.0, 110.0 / 97, 4e4, 0.1, 10.0)
    rate = c.max_rate_rad_s * 0.01
    assert np.all(np.abs(np.diff(pitch)) <= rate + 1e-12)
    assert pitch.min() == pytest.approx(0.03, abs=1e-12) and pitch[-1] == pytest.approx(0.03, abs=1e-12)
    assert discon_values(edited(tmp_path, PC_MinPit=0.03))["min_pitch_rad"] == 0.03


def test_notch_is_unit_at_dc_and_blocks_its_frequency():
    dt, w, n = 0.01, 6.28, 6000
    wd = 2.0 / dt * math.atan(w * dt / 2.0)  # the bilinear transform's image of the analogue notch
    t = np.arange(n) * dt
    for x, expect in ((np.full(n, 3.0), 3.0), (np.sin(wd * t), 0.0)):
        y, s = np.zeros(n), [x[0]] * 4
        for k in range(n):
            y[k] = notch_step(s[0], s[1], s[2], s[3], x[k], w, 0.0, 0.25, dt)
            s = [x[k], s[0], y[k], s[2]]
        assert np.max(np.abs(y[n // 2:] - expect)) < 1e-6


def test_the_wind_speed_estimator_finds_the_wind_of_a_steady_rotor():
    """At a steady operating point (rated speed, torque equal to the aerodynamic torque of the DISCON's
    Cp table at 14 m/s and 10 deg) ROSCO's extended Kalman filter goes to 14 m/s from its start at 11."""
    c = rosco_controller(NREL, {"ss_mode": 0})
    wr, beta, v = c.ref_gen_speed / c.we_gearbox_ratio, math.radians(10.0), 14.0
    from jaxwind.rosco import interp2d_clamped

    cp = float(interp2d_clamped(c.cp_pitch_deg, c.cp_tsr, c.cp_table, 10.0, wr * c.we_blade_radius_m / v))
    aero = 0.5 * c.we_air_density * math.pi * c.we_blade_radius_m**2 * v**3 * cp / wr
    _, aux = _replay_constant(c, 6000, c.ref_gen_speed, wr, aero / c.we_gearbox_ratio, beta, 11.0)
    est = aux["rosco_wind_estimate"]
    # the mean-wind state is a slow random walk: 0.3 % off after 60 s, closing in
    assert est[-1] == pytest.approx(v, abs=0.05) and abs(est[-1] - v) < abs(est[len(est) // 2] - v)
    ps = float(np.interp(est[-1], c.ps_wind_speeds, c.ps_min_pitch_rad))  # of the (settled) filtered estimate
    assert aux["rosco_min_pitch_deg"][-1] == pytest.approx(math.degrees(max(ps, c.fine_pitch_rad)), abs=0.01)


# ---- the NREL-5MW turbine -------------------------------------------------------------------
def test_the_nrel5mw_turbine_is_registered_with_its_definition():
    from jaxwind.registry import turbine, turbine_names
    from jaxwind.torque import rotor_optimum

    assert "nrel5mw" in turbine_names()
    p = turbine("nrel5mw")
    d = read_discon(NREL)
    assert p.generator.rated_gen_speed == pytest.approx(d["PC_RefSpd"], rel=1e-5)
    assert p.rated_gen_torque == pytest.approx(d["VS_RtTq"], rel=1e-4)
    assert p.gen_torque_max == pytest.approx(d["VS_MaxTq"], rel=1e-4)
    assert p.drivetrain.gear_ratio == d["WE_GearboxRatio"] and p.rotor_radius == d["WE_BladeRadius"]
    jtot = p.drivetrain.rotor_inertia + p.drivetrain.gear_ratio**2 * p.drivetrain.gen_inertia
    assert jtot == pytest.approx(d["WE_Jtot"], rel=3e-3)
    cp_max, tsr_opt, _ = rotor_optimum(p)
    assert 0.46 < cp_max < 0.49 and tsr_opt == pytest.approx(d["VS_TSRopt"], abs=0.51)
    from importlib import resources

    assert resources.files("jaxwind").joinpath("data", "Cp_Ct_Cq.NREL5MW.txt").is_file()


def test_the_reference_speed_is_checked_against_the_turbine():
    from jaxwind.registry import turbine

    c = ROSCOPitch.from_discon(NREL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        own = c.bind(turbine("nrel5mw"))
    assert own.run_warnings == ()
    with pytest.warns(RuntimeWarning, match=r"PC_RefSpd = 122.91 rad/s differs from the turbine's rated generator "
                                            r"speed 162 rad/s by -24.1 %"):
        other = c.bind(jw.default_params())
    assert len(other.run_warnings) == 1
    m = other.derived_metrics({"flag_code": np.zeros(1)}, None)
    assert m["rosco_ref_speed_warning"][0] == 1.0 and m["rosco_ref_speed_ratio"][0] == pytest.approx(122.90967 / 162)
    assert own.derived_metrics({"flag_code": np.zeros(1)}, None)["rosco_ref_speed_warning"][0] == 0.0


def test_the_nrel5mw_discon_holds_rated_power_on_its_turbine_in_turbulence():
    from jaxwind.registry import turbine

    params = turbine("nrel5mw")
    ctrl = ROSCOPitch.from_discon(NREL)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = jw.simulate(ctrl, jw.turbulent_wind(16.0, turbulence="B"), params=params, key=3,
                          config=jw.SimConfig(duration_s=40.0, record_every_s=0.1, dtype="float64", eval_start_s=10.0))
    assert res.controller.run_warnings == ()
    assert not bool(res.metrics["flagged"][0])
    tr = res.trajectory(0)
    tr = tr[tr.time_s >= 10.0]
    assert abs(tr.gen_power.mean() / 5e6 - 1.0) < 0.01
    assert abs(tr.gen_speed.mean() / params.generator.rated_gen_speed - 1.0) < 0.03
    assert res.metrics["rosco_ref_speed_warning"][0] == 0.0


# ---- imports ------------------------------------------------------------------------------
def _imports(path: Path) -> set:
    """The jaxwind modules a module imports, also inside functions."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            out.add((node.module or "").split(".")[0] or "__init__")
            if node.module is None:
                out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("jaxwind."):
            out.add(node.module.split(".")[1])
    return out


def test_rosco_imports_no_module_that_imports_it_back():
    pkg = Path(jw.__file__).parent
    mine = {"rosco", "nrel5mw", "torque"}
    for name in mine:
        for dep in _imports(pkg / f"{name}.py"):
            f = pkg / f"{dep}.py"
            if f.is_file():
                assert name not in _imports(f), f"{name} imports {dep}, which imports {name} back"


# ---- ROSCO's torque controller ---------------------------------------------------------------
def test_the_rosco_torque_law_reads_the_discon_and_refuses_other_modes(tmp_path, capsys):
    from jaxwind.registry import turbine
    from jaxwind.rosco import ROSCOTorque

    t = ROSCOTorque.from_discon(NREL)
    d = read_discon(NREL)
    assert (t.tsr_opt, t.kp, t.ki, t.rgn2_gain) == (d["VS_TSRopt"], d["VS_KP"], d["VS_KI"], d["VS_Rgn2K"])
    assert t.pitch.we_mode == 2 and t.pitch.ps_mode == 1
    p = turbine("nrel5mw")
    w = np.array([80.0, 100.0, t.ref_speed, 130.0])
    tg = t.steady_torque(w, p)
    np.testing.assert_allclose(tg[:2], d["VS_Rgn2K"] * w[:2] ** 2)
    np.testing.assert_allclose(tg[2:], d["VS_RtPwr"] / (d["VS_GenEff"] / 100) / w[2:])
    with pytest.raises(ValueError, match=r"VS_ControlMode = 2: TSR tracking .*; the file has VS_ControlMode = 1"):
        ROSCOTorque.from_discon(edited(tmp_path, VS_ControlMode=1))
    args = cli.build_parser().parse_args(["simulate", "--torque-law", "rosco", "--discon", str(NREL), "--out", "x"])
    assert isinstance(cli._torque(args), ROSCOTorque)
    rc = cli.main(["simulate", "--torque-law", "rosco", "--out", "/nonexistent-dir/x"])
    assert rc == 2 and "--torque-law rosco needs --discon" in capsys.readouterr().err
    rc = cli.main(["simulate", "--torque-law", "rosco", "--discon", str(NREL), "--kopt", "2", "--out", "/nonexistent-dir/x"])
    assert rc == 2 and "--kopt do not apply to --torque-law rosco" in capsys.readouterr().err
