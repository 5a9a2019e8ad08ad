import json

import numpy as np
import pandas as pd
import pytest

from jaxwind.cli import main

COLUMNS = ["time_s", "wind_speed", "rotor_speed", "gen_speed", "pitch_deg", "pitch_ref_deg", "gen_torque",
           "gen_power", "torsion_rate", "tower_velocity"]


@pytest.fixture
def wind_file(tmp_path):
    f = tmp_path / "wind.csv"
    f.write_text("time_s,wind_speed\n0,18\n4,18\n4,20\n12,20\n")
    return f


@pytest.mark.parametrize("controller", ["ibc", "fixed-pitch"])
def test_simulate_writes_trajectory_and_metrics(tmp_path, wind_file, controller, capsys):
    out = tmp_path / controller
    rc = main(["simulate", "--controller", controller, "--wind-file", str(wind_file), "--duration", "12",
               "--no-noise", "--record-every", "0.1", "--faults", "dynamic-change", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    df = pd.read_csv(out / "trajectory.csv")
    assert list(df.columns[: len(COLUMNS)]) == COLUMNS
    assert len(df) == 120 and df.time_s.iloc[-1] == pytest.approx(11.9)
    assert np.allclose(df.wind_speed[df.time_s < 4], 18.0) and np.allclose(df.wind_speed[df.time_s >= 4], 20.0)
    m = json.loads((out / "metrics.json").read_text())
    for k in ("C1", "C2", "C3"):
        assert np.isfinite(m[k]) and m[k] >= 0
    assert m["C3"] == pytest.approx(np.max(np.abs(df.gen_power - 4.8e6)), rel=0.2)
    # the step of wind raises the pitch under the IBC and not under fixed pitch
    rise = df.pitch_deg.iloc[-1] - df.pitch_deg.iloc[0]
    assert (rise > 2.0) if controller == "ibc" else (abs(rise) < 1e-9)


@pytest.mark.parametrize("argv, match", [
    (["--wind-speed", "-2"], "--wind-speed must lie in [0, 40] m/s"),
    (["--wind-speed", "1e6"], "--wind-speed must lie in [0, 40] m/s"),
    (["--record-every", "100"], "--record-every 100 s is longer than --duration"),
    (["--seed", "99999999999999999999"], "--seed must lie in [0, 2^63)"),
    (["--dt", "0"], "--dt must be a finite number > 0"),
    (["--wind-file", "/nonexistent.csv"], "does not exist"),
    (["--wind-speed", "9", "--as-published"], "no full-load trim"),
    (["--wind-speed", "2"], "below the cut-in wind speed"),
    (["--controller", "fixed-pitch", "--pitch-deg", "-10"], "outside the actuator's range"),
    (["--torque-filter-hz", "abc"], "--torque-filter-hz must be a number"),
])
def test_bad_cli_input_exits_with_a_message(tmp_path, argv, match, capsys):
    try:
        rc = main(["simulate", "--duration", "1", "--out", str(tmp_path / "o"), *argv])
    except SystemExit as exc:  # argparse type errors
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_unknown_fault_scenario_is_rejected(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--faults", "meltdown", "--out", str(tmp_path)])
    assert exc.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_demo_writes_both_figures(tmp_path):
    assert main(["demo", "--duration", "20", "--out", str(tmp_path)]) == 0
    for stem in ("", "_as_published"):
        assert (tmp_path / f"demo{stem}.png").stat().st_size > 10_000
        assert json.loads((tmp_path / f"metrics{stem}.json").read_text())["C1"] > 0
    base = json.loads((tmp_path / "metrics.json").read_text())
    paper = json.loads((tmp_path / "metrics_as_published.json").read_text())
    assert base["torque_controller"]["filter_hz"] == 1.0 and paper["torque_controller"]["filter_hz"] is None


def test_simulate_adaptive_pid_with_design_overrides(tmp_path, capsys):
    out = tmp_path / "apid"
    rc = main(["simulate", "--controller", "adaptive-pid", "--lam", "0.4", "--sigma0", "0.5", "--wind-speed", "18",
               "--turbulence", "B", "--rotor-average", "--duration", "10", "--record-every", "0.5", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    assert "z_ultimate" in m and m["z_bound_max_abs"] > 0
    df = pd.read_csv(out / "trajectory.csv")
    assert df.wind_speed.std() > 0.1  # turbulent
    rc = main(["simulate", "--controller", "ibc", "--lam", "0.4", "--duration", "1", "--out", str(tmp_path / "x")])
    assert rc == 2 and "apply to --controller adaptive-pid only" in capsys.readouterr().err


def test_modes_writes_a_table_and_a_campbell_figure(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["modes", "--wind-speed", "3:14:5.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "skipped 1 wind speed(s) below the cut-in" in text and "every mode is damped" in text
    df = pd.read_csv(out / "modes.csv")
    assert sorted(df.wind_speed.unique()) == [8.5, 14.0]
    assert {"torsion", "tower"} <= set(df.label) and (out / "campbell.png").stat().st_size > 10_000
    assert json.loads((out / "modes.json").read_text())["torque_controller"]["filter_hz"] == 1.0
    # the raw-speed constant-power law: the torsion mode grows, and the command says so
    assert main(["modes", "--torque-filter-hz", "none", "--wind-speed", "18", "--out", str(tmp_path / "r")]) == 0
    assert "UNSTABLE (negative damping): torsion" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["--wind-speed", "25:4:1"], "START:STOP:STEP"),
    (["--wind-speed", "2"], "no wind speed at or above 3.36"),
    (["--controller", "fixed-pitch"], "need --pitch-deg"),
    (["--kd", "1"], "apply to --controller mfo-pid only"),
])
def test_bad_modes_input_exits_with_a_message(tmp_path, argv, match, capsys):
    try:
        rc = main(["modes", "--out", str(tmp_path / "o"), *argv])
    except SystemExit as exc:  # argparse type errors
        rc = exc.code
    assert rc == 2
    assert match in capsys.readouterr().err


def test_simulate_below_rated_with_the_torque_options(tmp_path, capsys):
    out = tmp_path / "low"
    assert main(["simulate", "--wind-speed", "9", "--duration", "20", "--torque-law", "constant-torque",
                 "--friction-compensation", "--record-every", "1", "--out", str(out)]) == 0, capsys.readouterr().err
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["trim"]["full_load"] is False and doc["torque_controller"]["friction_compensation"] is True
    assert doc["torque_controller"]["law"] == "constant-torque" and doc["metrics"]["region_switches"] == 0
    df = pd.read_csv(out / "trajectory.csv")
    assert (df.full_load == 0).all() and (df.pitch_deg == -2.0).all()


def test_simulate_a_variant_of_the_adaptive_law(tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["simulate", "--controller", "adaptive-pid", "--wind-speed", "9", "--duration", "30",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "FLAGGED" in text and "Nussbaum gain changed sign" in text
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["C1"] is None and doc["metrics"]["flag_code"] == 6  # no criteria for a flagged run: null
    assert main(["simulate", "--controller", "adaptive-pid", "--variant", "antiwindup", "--wind-speed", "9",
                 "--duration", "30", "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["C1"] > 0 and doc["pitch_controller"]["antiwindup"] is True
    assert doc["metrics"]["xi_drift_margin_s"] == "inf"
    assert main(["simulate", "--controller", "ibc", "--variant", "antiwindup", "--out", str(out)]) == 2
    assert "apply to --controller adaptive-pid only" in capsys.readouterr().err
