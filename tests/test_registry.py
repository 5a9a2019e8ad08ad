"""One way in for every component: registered and user-written controllers, turbines from files and
randomised turbine parameters, from Python, a study file and the command line."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import jaxwind as jw
from jaxwind import registry
from jaxwind import study as st
from jaxwind.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "gain_scheduled_pi"


def short(study, **kw):
    return dataclasses.replace(study, **{"samples": 4, "chunk_size": 4, "duration_s": 20.0, "eval_start_s": 5.0,
                                         "loads": False, **kw})


def test_the_example_controller_runs_in_a_study_from_its_toml(tmp_path):
    study = short(st.load_study(EXAMPLE / "study.toml"))
    assert [s.kind for s in study.controllers] == ["ibc", "gain-scheduled-pi"]
    assert "gain-scheduled-pi" in registry.controller_kinds()
    df = pd.read_parquet(st.run_study(study, tmp_path / "o", progress=False))
    gs = df[df.controller == "gs-pi"]
    assert len(gs) == 4 and not gs.flagged.any()
    # its own aux channel is reported, and it regulates: mean power within a few % of rated above rated
    assert "gain_scale_max_abs" in gs
    above = gs[gs.wind_speed > 14]
    assert len(above) and np.all(np.abs(above.mean_power / 4.8e6 - 1) < 0.05)
    # the randomised design value reached both controllers, per turbine
    for label in ("ibc", "gs-pi"):
        assert df[df.controller == label].C1.nunique() == 4


def test_a_class_named_by_module_path_runs_without_registering(tmp_path):
    doc = {"study": {"samples": 2, "chunk_size": 2, "duration_s": 10.0},
           "plugins": [str(EXAMPLE / "gspi.py")],
           "controllers": [{"kind": "gspi:GainScheduledPI", "label": "by-path", "kp": 3.0}],
           "loads": {"enabled": False}}
    s = st.parse_study(doc, "inline")
    assert s.controllers[0].cls.__name__ == "GainScheduledPI"
    df = pd.read_parquet(st.run_study(s, tmp_path / "o", progress=False))
    assert list(df.controller.unique()) == ["by-path"] and not df.flagged.any()


def test_registry_refuses_a_taken_name_and_unknown_kinds():
    with pytest.raises(ValueError, match="already registered"):
        registry.register_controller("ibc", jw.MFOPID)
    with pytest.raises(ValueError, match="unknown controller kind 'lqr'; registered: .*ibc"):
        registry.controller_entry("lqr")
    with pytest.raises(ValueError, match="cannot be imported"):
        registry.controller_entry("no_such_module_xyz:Thing")
    with pytest.raises(ValueError, match="is a design value of none of the controllers"):
        st.parse_study({"study": {"samples": 2}, "controllers": [{"kind": "ibc"}], "design": {"lam": 1.0}})


def test_a_turbine_from_a_file_equals_replace_params(tmp_path):
    f = tmp_path / "turbine.toml"
    f.write_text('[drivetrain]\nshaft_damping = {value = 5000.0, unit = "N m s/rad"}\n'
                 '[pitch]\nrate_max_deg = 6.0\n')
    loaded = jw.load_params(f)
    by_hand = jw.replace_params(jw.default_params(), {"drivetrain.shaft_damping": 5000.0, "pitch.rate_max_deg": 6.0})
    assert loaded == by_hand
    g = tmp_path / "turbine.json"
    g.write_text(json.dumps({"drivetrain.shaft_damping": 5000.0, "pitch": {"rate_max_deg": 6.0}}))
    assert jw.load_params(g) == by_hand
    cfg = jw.SimConfig(duration_s=20.0, noise=False)
    wind = jw.turbulent_wind(17.0, "B")
    a = jw.simulate(jw.IBC(), wind, params=loaded, config=cfg).metrics
    b = jw.simulate(jw.IBC(), wind, params=by_hand, config=cfg).metrics
    c = jw.simulate(jw.IBC(), wind, config=cfg).metrics
    assert a["C2"] == b["C2"] and a["C2"] != c["C2"]
    # the same turbine named by a study's [turbine] table, and by the command line
    s = st.parse_study({"study": {"samples": 1}, "controllers": [{"kind": "ibc"}], "turbine": {"base": str(f)}})
    assert s.turbine_params() == by_hand


@pytest.mark.parametrize("text, match", [
    ("[drivetrain]\nshaft_dampng = 1.0\n", "unknown parameter 'drivetrain.shaft_dampng'"),
    ('[drivetrain]\nshaft_damping = {value = 1.0, unit = "kN m s/rad"}\n', "read in 'N m s/rad'"),
    ("[pitch]\nrate_max_deg = -1.0\n", "pitch.rate_max_deg must be finite and > 0"),
    ("[rotor]\ntable = 'missing.txt'\n", "rotor table .*missing.txt does not exist"),
    ("rotor_radius = 'long'\n", "rotor_radius must be a finite number \\(m\\)"),
])
def test_bad_turbine_files_name_the_parameter(tmp_path, text, match):
    f = tmp_path / "t.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        jw.load_params(f)


def test_randomised_turbine_parameters_are_inputs_of_the_study(tmp_path):
    doc = {"study": {"samples": 4, "chunk_size": 4, "duration_s": 15.0, "eval_start_s": 3.0, "seed": 2},
           "controllers": [{"kind": "ibc"}],
           "inputs": {"wind_speed": 17.0},
           "turbine": {"drivetrain": {"shaft_damping": {"dist": "uniform", "low": 100.0, "high": 1e5}},
                       "tower.hub_height": 90.0},
           "loads": {"enabled": False}}
    s = st.parse_study(doc, "inline")
    assert s.randomised == ["turbine.drivetrain.shaft_damping"]
    df = pd.read_parquet(st.run_study(s, tmp_path / "o", progress=False))
    col = df["turbine.drivetrain.shaft_damping"]
    assert col.between(100.0, 1e5).all() and col.nunique() == 4
    # each turbine ran with its own damping: the same run of one turbine by hand gives its row
    rows = st.sample_inputs(s)
    inputs = st.build_inputs(s, rows.iloc[[1]], s.controllers[0])
    assert float(inputs.params.drivetrain.shaft_damping[0]) == col.iloc[1] and inputs.params.tower.hub_height == 90.0
    one = jw.simulate(inputs.controller, inputs.wind, torque=inputs.torque, faults=inputs.faults, params=inputs.params,
                      config=st.sim_config(s), key=s.seed, turbine_ids=rows.wind_seed.iloc[[1]].to_numpy())
    assert one.metrics["C2"][0] == df.C2.iloc[1]
    with pytest.raises(ValueError, match="unknown turbine parameter turbine.drivetrain.stiffness"):
        st.parse_study({**doc, "turbine": {"drivetrain": {"stiffness": 1.0}}}, "inline")


def test_the_command_line_runs_a_plugin_controller_and_a_turbine_file(tmp_path, capsys):
    f = tmp_path / "t.toml"
    f.write_text("[pitch]\nrate_max_deg = 6.0\n")
    assert main(["simulate", "--plugin", str(EXAMPLE / "gspi.py"), "--controller", "gain-scheduled-pi",
                 "--set", "kp=3", "--set", "pitch_knee_deg=5", "--turbine", str(f), "--wind-speed", "18",
                 "--duration", "5", "--record-every", "1", "--out", str(tmp_path / "o")]) == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["controller"] == "gain-scheduled-pi"
    assert main(["simulate", "--controller", "ibc", "--set", "kp_typo=3", "--duration", "5",
                 "--out", str(tmp_path / "p")]) == 2
    assert "unknown field 'kp_typo'" in capsys.readouterr().err


def test_every_registration_checks_its_defaults_against_their_own_range(tmp_path, capsys):
    import jaxwind as jw
    from jaxwind import faults as fl

    with pytest.raises(ValueError, match=r"fault kind 'bad_kind' \(plugin .*test_registry.py, line \d+\): parameter "
                                         r"'bad_default' default 50.0 deg lies outside its own range \[-20, 20\]"):
        fl.register_fault("bad_kind", point="pitch_command", apply=lambda v, f, t, p: v,
                          params=[fl.FaultParam("bad_default", 50.0, -20.0, 20.0, "deg")])
    assert "bad_kind" not in {k.name for k in fl.fault_kinds()}
    with pytest.raises(ValueError, match=r"parameter 'bad_mode' default 'loud' is not one of its allowed values"):
        fl.register_fault("bad_kind", point="pitch_command", apply=lambda v, f, t, p: v,
                          params=[fl.FaultParam("bad_mag", 0.0, -1.0, 1.0, "deg"),
                                  fl.FaultParam("bad_mode", "loud", None, None, "-", frozenset({"quiet"}))])

    @jw.pytree_dataclass
    class Wide:
        kp: float = 5.0
        design_ranges = {"kp": (0.0, 1.0)}

    with pytest.raises(ValueError, match=r"controller kind 'wide' \(plugin .*test_registry.py, line \d+, class .*Wide\): "
                                         r"field 'kp' default 5.0 lies outside its own range \[0, 1\]"):
        registry.register_controller("wide", Wide)
    assert "wide" not in registry.controller_kinds()
    with pytest.raises(ValueError, match=r"turbine 'tiny' \(plugin .*\): parameter rotor_radius must be"):
        registry.register_turbine("tiny", lambda: jw.default_params()._replace(rotor_radius=-1.0))
    assert "tiny" not in registry.turbine_names()
    # through a study's plugin file: one message naming the plugin's file (exit 2, not a bug)
    plugin = tmp_path / "badfault.py"
    plugin.write_text("from jaxwind import faults as fl\n"
                      "fl.register_fault('bad_kind2', point='pitch_command', apply=lambda v, f, t, p: v,\n"
                      "                  params=[fl.FaultParam('bad_default2', 50.0, -20.0, 20.0, 'deg')])\n")
    toml = tmp_path / "s.toml"
    toml.write_text('plugins = ["badfault.py"]\n[study]\nname = "s"\nsamples = 2\nduration_s = 1\n'
                    '[[controllers]]\nkind = "ibc"\n')
    rc = main(["mc", str(toml), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "badfault.py" in err and "'bad_default2' default 50.0 deg lies outside its own range" in err
