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
    (["--wind-speed", "-2"], "--wind-speed must be >= 0"),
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


def test_demo_writes_a_figure(tmp_path):
    assert main(["demo", "--duration", "20", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "metrics.json").read_text())["C1"] > 0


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
