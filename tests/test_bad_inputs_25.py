"""The bad inputs of issue 25 that ran without a word: each now gets one line naming the field and the
allowed range, the same from a turbine file, a study file and the command line. No simulation runs.

- a turbine whose ``limits.cut_in_wind_speed`` lies above its ``limits.cut_out_wind_speed``;
- ``[dlc]`` bins outside the turbine's power-production range (DLC 1.2 is power production between
  cut-in and cut-out; no start-up or shut-down is modelled, so a bin above cut-out or below cut-in
  would report lifetime DELs and energy the turbine never sees): an error naming the bins and the range;
- ``[tune] parameters = []`` (it tuned every value instead of saying the list is empty);
- a turbulence intensity: ``--ti`` and a study's ``inputs.ti`` follow one rule, ``wind.check_ti``.
"""

from pathlib import Path

import numpy as np
import pytest

import jaxwind as jw
from jaxwind import study as st
from jaxwind import wind as W
from jaxwind.cli import main

STUDY = """
[study]
name = "bad"
samples = 2
duration_s = 10
{turbine}
[[controllers]]
kind = "ibc"
{extra}
"""


def study_file(tmp_path, extra="", turbine=""):
    f = tmp_path / "s.toml"
    f.write_text(STUDY.format(extra=extra, turbine=turbine))
    return f


def one_line(text):
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


def refused(path, match):
    with pytest.raises(ValueError, match=match) as exc:
        st.load_study(path)
    one_line(str(exc.value))
    return str(exc.value)


# --------------------------------------------------------------------------------------------
# Cut-in above cut-out
# --------------------------------------------------------------------------------------------
CUT = r"limits.cut_in_wind_speed must lie below limits.cut_out_wind_speed \(m/s\), got 30 and 25"


def test_a_turbine_file_with_cut_in_above_cut_out_is_refused(tmp_path, capsys):
    t = tmp_path / "turbine.toml"
    t.write_text("[limits]\ncut_in_wind_speed = 30\ncut_out_wind_speed = 25\n")
    with pytest.raises(ValueError, match=CUT):
        jw.load_params(t)
    # a study whose [turbine] names the file, or sets the value itself
    refused(study_file(tmp_path, turbine=f'\n[turbine]\nbase = "{t}"\n'), CUT)
    refused(study_file(tmp_path, turbine="\n[turbine]\nlimits.cut_in_wind_speed = 30\n"), "cut_in_wind_speed")
    refused(study_file(tmp_path, turbine="\n[turbine]\nlimits.cut_in_wind_speed = 20\nlimits.cut_out_wind_speed = 18\n"),
            r"\[turbine\]: .*got 20 and 18")
    # a pair that is valid only together is accepted (each value is not checked alone first)
    both = "\n[turbine]\nlimits.cut_in_wind_speed = 26\nlimits.cut_out_wind_speed = 30\n"
    assert dict(st.load_study(study_file(tmp_path, turbine=both)).turbine_fixed)["limits.cut_out_wind_speed"] == 30
    # the command line: one line, exit code 2
    assert main(["simulate", "--turbine", str(t), "--duration", "5", "--out", str(tmp_path / "o")]) == 2
    assert "cut_in_wind_speed must lie below limits.cut_out_wind_speed" in one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_per_turbine_limits_name_the_first_turbine_with_an_empty_range():
    p = jw.replace_params(jw.default_params(), {"limits.cut_in_wind_speed": np.array([3.0, 26.0, 4.0])})
    with pytest.raises(ValueError, match="got 26 and 25"):
        jw.validate_params(p)
    jw.validate_params(jw.replace_params(jw.default_params(), {"limits.cut_in_wind_speed": np.array([3.0, 24.9])}))


# --------------------------------------------------------------------------------------------
# DLC bins outside cut-in .. cut-out
# --------------------------------------------------------------------------------------------
def test_dlc_bins_above_the_cut_out_are_refused_naming_them_and_the_range(tmp_path):
    msg = refused(study_file(tmp_path, "[dlc]\nwind_speeds = [10, 25, 32, 40]\n"), r"dlc.wind_speeds must lie within")
    assert "[32.0, 40.0]" in msg and ", 25] m/s" in msg  # the bins outside, and the range up to the cut-out
    # the same through dlc.bins, and against the study's own turbine (a lower cut-out)
    refused(study_file(tmp_path, "[dlc]\nbins = {low = 4, high = 24, step = 2}\n",
                       turbine="\n[turbine]\nlimits.cut_out_wind_speed = 20\n"), r"20\] m/s .*\[22.0, 24.0\]")
    # a randomised cut-out counts by its lowest value
    refused(study_file(tmp_path, "[dlc]\nwind_speeds = [8, 14, 20]\n",
                       turbine='\n[turbine]\nlimits.cut_out_wind_speed = {dist = "uniform", low = 18, high = 26}\n'),
            r"\[20.0\] outside")
    # the default bins (4 to 24 m/s) and the shipped DLC study are inside the range
    assert st.load_study(study_file(tmp_path, "[dlc]\n")).dlc.wind_speeds[-1] == 24.0
    assert st.load_study(Path(__file__).resolve().parents[1] / "studies" / "dlc12.toml").dlc.wind_speeds[-1] == 24.0


def test_dlc_bins_below_the_cut_in_are_refused(tmp_path):
    # the benchmark rotor needs 3.36 m/s (jaxwind.cut_in_wind_speed) above its 3 m/s limit
    cut_in = jw.cut_in_wind_speed(jw.default_params())
    assert 3.0 < cut_in < 4.0
    msg = refused(study_file(tmp_path, "[dlc]\nwind_speeds = [3, 5, 7]\n"), r"dlc.wind_speeds must lie within")
    assert f"[{cut_in:.4g}, 25]" in msg and "[3.0]" in msg
    # a turbine file's higher cut-in
    refused(study_file(tmp_path, "[dlc]\nwind_speeds = [4, 6, 8]\n",
                       turbine="\n[turbine]\nlimits.cut_in_wind_speed = 5\n"), r"\[5, 25\] m/s .*\[4.0\]")


# --------------------------------------------------------------------------------------------
# [tune] parameters = []
# --------------------------------------------------------------------------------------------
def test_an_empty_tune_parameter_list_is_refused(tmp_path):
    refused(study_file(tmp_path, "[tune]\nparameters = []\n"), r"tune.parameters is empty")
    # leaving the key out still means every tunable value; a named list is kept
    assert st.load_study(study_file(tmp_path, "[tune]\n")).tune.parameters == ()
    assert st.load_study(study_file(tmp_path, '[tune]\nparameters = ["kp"]\n')).tune.parameters == ("kp",)


# --------------------------------------------------------------------------------------------
# One rule for a turbulence intensity
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ti", ["1", "0.6", "0", "-0.1"])
def test_ti_outside_the_rule_is_refused_alike_on_the_command_line_and_in_a_study(tmp_path, capsys, ti):
    rule = r"must be finite and in \(0, 0.5\] \(turbulence intensity sigma/V\)"
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--ti", ti, "--wind-speed", "15", "--duration", "5", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "argument --ti: --ti must be finite and in (0, 0.5]" in line and "Traceback" not in line
    refused(study_file(tmp_path, f"[inputs]\nti = {ti}\n"), "inputs.ti " + rule)
    with pytest.raises(ValueError, match="ti " + rule):
        W.turbulent_wind(15.0, ti=float(ti))


def test_ti_inside_the_rule_is_accepted_alike(tmp_path):
    from jaxwind.cli import build_parser

    args = build_parser().parse_args(["simulate", "--ti", "0.5", "--out", str(tmp_path)])
    assert args.ti == 0.5
    assert st.load_study(study_file(tmp_path, "[inputs]\nti = 0.5\n")).inputs["ti"].args == (0.5,)
    # a distribution counts by the ends of its support
    st.load_study(study_file(tmp_path, '[inputs]\nti = {dist = "uniform", low = 0.05, high = 0.5}\n'))
    refused(study_file(tmp_path, '[inputs]\nti = {dist = "uniform", low = 0.0, high = 0.2}\n'), "inputs.ti .*got 0.0")
    refused(study_file(tmp_path, '[inputs]\nti = {dist = "choice", values = [0.1, 0.7]}\n'), "inputs.ti .*got 0.7")
    refused(study_file(tmp_path, '[inputs]\nti = {dist = "normal", mean = 0.1, std = 0.05}\n'), "inputs.ti")
    # the IEC normal turbulence model's largest intensity over the study winds lies inside the rule
    assert float(jw.iec_sigma(3.0, "A") / 3.0) < W.TI_MAX
