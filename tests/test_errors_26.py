"""Issue 26 (and the `--set`/`--plugin` items of issue 25): every exception from user input or
user code reaches the user as one line naming the file, field or plugin (a plugin's own traceback
may follow, marked as the plugin's), a bug in jaxwind says so; the size check from the measured
per-turbine rate; no figures for a flagged run; chunk files verified over every column; a run
folder keyed by the study's content; `[turbine]` values as turbine files give them; a Dask cluster
without workers reported instead of waited for."""

import json

import numpy as np
import pandas as pd
import pytest

from jaxwind import cli
from jaxwind import study as st


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxwind: error: "), err
    assert "Traceback" not in err
    return lines[0]


# --------------------------------------------------------------------------------------------
# One line for bad input, the plugin named for user code, a bug as a bug
# --------------------------------------------------------------------------------------------
STUDY = """
[study]
name = "e26"
samples = 2
chunk_size = 1
duration_s = 4
seed = 3

[[controllers]]
kind = "ibc"
{extra_controller}

[inputs]
wind_speed = {wind}
"""


def write_study(path, wind="24", extra_controller=""):
    path.write_text(STUDY.format(wind=wind, extra_controller=extra_controller))
    return path


@pytest.mark.parametrize("spec, missing", [('{dist = "uniform", high = 20}', "low"),
                                           ('{dist = "loguniform", low = 12}', "high")])
def test_a_distribution_without_its_bounds_is_one_line(tmp_path, capsys, spec, missing):
    f = write_study(tmp_path / "s.toml", wind=spec)
    rc, _, err = run_cli(["mc", f, "--out", tmp_path / "run"], capsys)
    line = one_line(err)
    assert rc == 2 and "inputs.wind_speed" in line and repr(missing) in line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_set_of_a_non_finite_value_is_one_line(tmp_path, capsys, value):
    rc, _, err = run_cli(["simulate", "--set", f"kp={value}", "--out", tmp_path / "o"], capsys)
    line = one_line(err)
    assert rc == 2 and "--set kp" in line and "finite" in line


def test_a_plugin_with_a_syntax_error_names_its_file_and_line(tmp_path, capsys):
    plugin = tmp_path / "broken_syntax.py"
    plugin.write_text("import math\n\ndef gain(x:\n    return x\n")
    rc, _, err = run_cli(["simulate", "--plugin", plugin, "--out", tmp_path / "o"], capsys)
    first, *rest = err.strip().splitlines()
    assert rc == 2
    assert first.startswith("jaxwind: error: plugin") and str(plugin) in first and "line 3" in first
    assert "SyntaxError" in first
    assert rest and rest[0] == "the plugin's own traceback (not jaxwind's):"
    assert "importlib" not in err and "registry.py" not in err  # none of jaxwind's import machinery


def test_a_plugin_that_raises_on_import_names_its_file_and_line(tmp_path, capsys):
    plugin = tmp_path / "raises_on_import.py"
    plugin.write_text("import math\n\nSCALE = 1 / 0\n")
    rc, _, err = run_cli(["simulate", "--plugin", plugin, "--out", tmp_path / "o"], capsys)
    first, *rest = err.strip().splitlines()
    assert rc == 2 and str(plugin) in first and "line 3" in first and "ZeroDivisionError" in first
    assert rest[0] == "the plugin's own traceback (not jaxwind's):"
    assert "SCALE = 1 / 0" in err and "_bootstrap" not in err and "registry.py" not in err


PLUGIN_CONTROLLER = '''
import jaxwind as jw


@jw.pytree_dataclass
class PickyPitch(jw.FixedPitch):
    def validate(self):
        raise ValueError("picky-pitch refuses every pitch")


jw.register_controller("picky-pitch", PickyPitch, replace=True)
'''


def test_a_plugins_value_error_names_the_plugin(tmp_path, capsys):
    plugin = tmp_path / "picky.py"
    plugin.write_text(PLUGIN_CONTROLLER)
    rc, _, err = run_cli(["simulate", "--plugin", plugin, "--controller", "picky-pitch", "--duration", "2",
                          "--out", tmp_path / "o"], capsys)
    first, *rest = err.strip().splitlines()
    assert rc == 2 and str(plugin) in first and "line 8" in first
    assert "ValueError: picky-pitch refuses every pitch" in first
    assert rest[0] == "the plugin's own traceback (not jaxwind's):" and "def validate" not in rest[0]
    assert not (tmp_path / "o").exists()


def test_a_bug_in_jaxwind_is_reported_as_one(monkeypatch, capsys):
    # a KeyError raised inside jaxwind (here: by a builtin it calls) is no user error
    monkeypatch.setattr(cli, "build_parser", {}.popitem)
    rc, _, err = run_cli(["simulate"], capsys)
    lines = err.splitlines()
    assert rc == cli.EXIT_BUG == 70
    assert lines[0].startswith("jaxwind: internal error: KeyError")
    assert lines[1].startswith("this is a bug in jaxwind") and "Traceback (most recent call last)" in err


# --------------------------------------------------------------------------------------------
# Size check, wrong option blamed, files, --out
# --------------------------------------------------------------------------------------------
def test_a_tiny_dt_for_one_turbine_is_refused_with_the_estimate(tmp_path, capsys):
    from jaxwind.simulation import MAX_TURBINE_STEPS

    # 1e11 RK4 steps of one turbine: under the batch limit of turbine-steps, but weeks at one turbine's rate
    assert 1e11 < MAX_TURBINE_STEPS
    rc, _, err = run_cli(["simulate", "--dt", "1e-10", "--duration", "10", "--out", tmp_path / "o"], capsys)
    line = one_line(err)
    assert rc == 2 and "about" in line and "days" in line and "JAXWIND_NO_SIZE_CHECK=1" in line
    assert "limit" in line and not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, start", [
    (["--dt", "100", "--duration", "60"], "--dt must lie in (0, 0.1] s"),
    (["--dt", "100"], "--dt must lie in (0, 0.1] s"),
    (["--dt", "0.003"], "the control step (--control-dt, default max(0.01 s, --dt)) must be"),
    (["--control-dt", "0.015"], "--control-dt must be a positive whole multiple of 0.01 s"),
])
def test_step_options_are_blamed_on_the_option_given(tmp_path, capsys, argv, start):
    rc, _, err = run_cli(["simulate", *argv, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and one_line(err).startswith("jaxwind: error: " + start), err


def test_input_files_are_named_and_a_folder_is_not_called_missing(tmp_path, capsys):
    folder = tmp_path / "a_folder.csv"
    folder.mkdir()
    binary = tmp_path / "rotor.txt"
    binary.write_bytes(bytes(range(256)) * 8)
    for option in ("--rotor-table", "--wind-file"):
        rc, _, err = run_cli(["simulate", option, folder, "--out", tmp_path / "o"], capsys)
        assert rc == 2 and one_line(err) == f"jaxwind: error: {option} {folder} is a folder, not a file"
    rc, _, err = run_cli(["simulate", "--rotor-table", binary, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and f"--rotor-table {binary}: not a text file" in one_line(err)


def test_out_under_proc_fails_before_the_run(tmp_path, capsys):
    import os

    if not os.path.isdir("/proc/self"):
        pytest.skip("no /proc")
    rc, out, err = run_cli(["simulate", "--duration", "2", "--out", "/proc/jaxwind-out"], capsys)
    assert rc == 2 and "--out /proc/jaxwind-out: a folder cannot be made in /proc" in one_line(err)
    assert out == ""  # nothing ran


# --------------------------------------------------------------------------------------------
# [turbine] of a study
# --------------------------------------------------------------------------------------------
def _study_doc(turbine):
    return {"study": {"samples": 2, "duration_s": 10}, "controllers": [{"kind": "ibc"}],
            "inputs": {"wind_speed": 18}, "turbine": turbine}


def test_study_turbine_accepts_value_and_unit_as_turbine_files_do(tmp_path):
    from jaxwind.parameters import load_params

    s = st.parse_study(_study_doc({"rotor_radius": {"value": 55.0, "unit": "m"},
                                   "drivetrain": {"shaft_damping": {"value": 900.0, "unit": "N m s/rad"}}}))
    f = tmp_path / "t.toml"
    f.write_text('rotor_radius = {value = 55.0, unit = "m"}\n'
                 '[drivetrain]\nshaft_damping = {value = 900.0, unit = "N m s/rad"}\n')
    from_file = load_params(f)
    p = s.turbine_params()
    assert float(p.rotor_radius) == float(from_file.rotor_radius) == 55.0
    assert float(p.drivetrain.shaft_damping) == float(from_file.drivetrain.shaft_damping) == 900.0
    with pytest.raises(ValueError, match=r"turbine.rotor_radius is read in 'm', got unit 'ft'"):
        st.parse_study(_study_doc({"rotor_radius": {"value": 180.0, "unit": "ft"}}))


@pytest.mark.parametrize("value", [-5.0, {"value": -5.0, "unit": "m"}, {"dist": "uniform", "low": -5.0, "high": 60.0}])
def test_a_negative_rotor_radius_in_a_study_is_reported_as_what_it_is(value):
    with pytest.raises(ValueError) as info:
        st.parse_study(_study_doc({"rotor_radius": value}))
    msg = str(info.value)
    assert "turbine.rotor_radius" in msg and "must be finite and > 0 (m)" in msg and "-5" in msg
    assert "schedule" not in msg


def test_a_flagged_simulate_run_writes_no_figures(tmp_path, capsys):
    # a pitch stuck at 0 deg in 24 m/s: over-speed, flagged within seconds
    out = tmp_path / "o"
    rc, stdout, _ = run_cli(["simulate", "--controller", "fixed-pitch", "--pitch-deg", "0", "--wind-speed", "24",
                             "--duration", "4", "--out", out], capsys)
    assert rc == 0 and "FLAGGED" in stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["metrics"]["flagged"] and m["C1"] is None and m["metrics"]["mean_power"] is None
    stats = pd.read_csv(out / "statistics.csv", index_col=0)
    assert stats["flagged"].all() and len(stats) > 10
    figures = [c for c in stats.columns if c not in ("flagged", "woehler_m")]
    assert {"del_1hz_n_eq_elapsed", "del_life_1e7", "max", "mean"} <= set(figures)
    assert stats[figures].isna().all().all()
    assert len(pd.read_csv(out / "trajectory.csv")) == 400  # the trajectory itself is kept, for diagnosis


# --------------------------------------------------------------------------------------------
# A study's folder: flagged rows, verified chunks, content fingerprint
# --------------------------------------------------------------------------------------------
FIXED = '[[controllers]]\nkind = "fixed-pitch"\nlabel = "stuck"\npitch_deg = 0.0'


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished study of two controllers at 24 m/s: the IBC, and a pitch stuck at 0 deg (over-speed:
    flagged)."""
    d = tmp_path_factory.mktemp("study")
    # a constant wind: a pitch stuck at 0 deg has no equilibrium to start from above about 24 m/s, where
    # a turbulent wind may start
    f = write_study(d / "e26.toml", wind='24\nturbulence = "off"', extra_controller=FIXED)
    study = st.load_study(f)
    path = st.run_study(study, d / "run", progress=False)
    return d, f, study, pd.read_parquet(path)


def test_a_flagged_row_has_no_figures(finished):
    _, _, _, df = finished
    stuck = df[df.controller == "stuck"]
    ibc = df[df.controller == "ibc"]
    assert stuck.flagged.all() and not ibc.flagged.any()
    for col in ("C1", "C2", "C3", "del_shaft_torque", "del_tower_base_moment"):
        assert stuck[col].isna().all() and np.isfinite(ibc[col]).all(), col


def test_an_edited_figure_is_found_and_recomputed(finished, tmp_path):
    import shutil

    from jaxwind import _io
    from jaxwind.study import runner

    d, _, study, df = finished
    run = tmp_path / "run"
    shutil.copytree(d / "run", run)
    path = runner.chunk_path(run, "ibc", 1)
    meta = _io.read_parquet_metadata(path)
    edited = pd.read_parquet(path)
    edited["C1"] = edited["C1"] * 0.5  # a figure changed, the metadata kept
    _io.write_parquet(path, edited, {runner.META_KEY: meta[runner.META_KEY]})
    with pytest.warns(RuntimeWarning, match=r"ibc__000001.parquet does not belong to this run \(its content is not"):
        again = pd.read_parquet(st.run_study(study, run, progress=False))
    pd.testing.assert_frame_equal(again, df)


def test_a_renamed_study_file_reuses_its_folder(finished, tmp_path, recwarn):
    import shutil

    d, f, _, df = finished
    run = tmp_path / "run"
    shutil.copytree(d / "run", run)
    renamed = tmp_path / "renamed.toml"
    renamed.write_text(f.read_text().replace('name = "e26"\n', ""))  # the name now from the file: "renamed"
    study = st.load_study(renamed)
    assert study.name == "renamed"
    again = pd.read_parquet(st.run_study(study, run, progress=False, max_chunks=0))
    pd.testing.assert_frame_equal(again, df)
    assert not [w for w in recwarn if "does not belong" in str(w.message)]


def test_a_different_study_is_refused_only_where_it_has_results(finished, tmp_path):
    d, f, _, _ = finished
    other = st.load_study(write_study(tmp_path / "other.toml", wind="23"))
    with pytest.raises(ValueError, match="holds results of a different study"):
        st.run_study(other, d / "run", progress=False, max_chunks=0)
    # a folder whose run stopped before its first chunk holds no results: the corrected study takes it
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "chunks").mkdir()
    (empty / "study.json").write_text(json.dumps({"fingerprint": "0123456789abcdef", "name": "e26", "kind": "study",
                                                  "chunk_size": 1}))
    assert st.run_study(other, empty, progress=False, max_chunks=0) is None
    assert json.loads((empty / "study.json").read_text())["fingerprint"] != "0123456789abcdef"


def test_a_study_the_engine_refuses_is_refused_before_its_folder_is_written(tmp_path, capsys):
    # calm and turbulent samples in one chunk: refused when the wind is built, so before the run
    f = tmp_path / "mixed.toml"
    f.write_text(STUDY.format(wind="18", extra_controller="").replace("chunk_size = 1", "chunk_size = 2")
                 .replace("seed = 3", "seed = 0") + 'turbulence = {dist = "choice", values = ["off", "B"]}\n')
    assert st.sample_inputs(st.load_study(f)).turbulence.nunique() == 2  # seed 0 mixes them
    rc, _, err = run_cli(["mc", f, "--out", tmp_path / "run"], capsys)
    assert rc == 2 and "mixes 'off' with turbulent samples" in one_line(err)
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------------------------------------
# A Dask cluster without workers
# --------------------------------------------------------------------------------------------
def test_a_dask_cluster_without_workers_is_reported_not_waited_for(tmp_path, capsys, monkeypatch):
    import time

    distributed = pytest.importorskip("distributed")
    from jaxwind.study import cluster

    monkeypatch.setattr(cluster, "NO_WORKER_TIMEOUT_S", 2.0)
    f = write_study(tmp_path / "s.toml")
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None,
                                  scheduler_kwargs={"dashboard_address": ":0"}) as lc:
        t0 = time.monotonic()
        rc, _, err = run_cli(["mc", f, "--out", tmp_path / "run", "--no-progress", "--dask-scheduler",
                              lc.scheduler_address], capsys)
        waited = time.monotonic() - t0
    line = one_line(err)
    assert rc == 1 and "the Dask cluster has had no worker for" in line and "0 of 2 chunk(s)" in line
    assert waited < 60
