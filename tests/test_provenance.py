"""Every run folder says what it ran (issue 36): the turbine (registered name, or file with its
sha256, and every parameter that differs from the registered default), the wind source (file with
its sha256, or generator and seed), jaxwind's version and commit, the packages, the CPU/devices."""

import hashlib
import json
import subprocess
from importlib.metadata import version
from pathlib import Path

import numpy as np

from jaxwind import provenance
from jaxwind import study as st
from jaxwind.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _software_is_recorded(p):
    assert p["jaxwind"]["version"] == __import__("jaxwind").__version__
    assert p["packages"]["jax"] == version("jax") and p["packages"]["numpy"] == np.__version__
    assert p["packages"]["jaxlib"] == version("jaxlib")
    assert p["cpu"]["cores"] >= 1 and p["cpu"]["machine"] and p["jax"]["devices"] and p["jax"]["backend"]
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert p["jaxwind"]["commit"].split("+")[0] == head.stdout.strip()


def test_simulate_records_the_turbine_file_its_changes_the_wind_and_the_software(tmp_path, capsys):
    turbine = tmp_path / "my_turbine.toml"
    turbine.write_text("rotor_radius = 60.0\n[drivetrain]\ngear_ratio = 90.0\n")
    out = tmp_path / "run"
    assert main(["simulate", "--turbine", str(turbine), "--turbulence", "B", "--seed", "4", "--duration", "1",
                 "--out", str(out)]) == 0
    p = json.loads((out / "metrics.json").read_text())["provenance"]
    assert p["turbine"]["file"] == str(turbine.resolve()) and p["turbine"]["sha256"] == _sha(turbine)
    assert p["turbine"]["base"] == "benchmark"
    assert p["turbine"]["differs"] == {"rotor_radius": 60.0, "drivetrain.gear_ratio": 90.0}
    assert p["wind"] == {"generator": "turbulent_wind", "model": "spectral", "mean_speed": 18.0, "turbulence": "B",
                         "ti": None, "rotor_average": True, "seed": 4}
    _software_is_recorded(p)


def test_a_registered_turbine_a_rotor_table_and_a_wind_file_are_recorded(tmp_path, capsys):
    wind = tmp_path / "wind.csv"
    wind.write_text("time_s,wind_speed\n0,16\n1,17\n")
    table = ROOT / "tests" / "data" / "rosco" / "NREL-5MW" / "Cp_Ct_Cq.NREL5MW.txt"
    out = tmp_path / "run"
    assert main(["simulate", "--turbine", "nrel5mw", "--rotor-table", str(table), "--wind-file", str(wind),
                 "--duration", "1", "--out", str(out)]) == 0
    p = json.loads((out / "metrics.json").read_text())["provenance"]
    assert p["turbine"]["name"] == "nrel5mw" and p["turbine"]["rotor_table"]["sha256"] == _sha(table)
    assert p["wind"] == {"file": str(wind.resolve()), "sha256": _sha(wind), "interp": "linear"}


def test_a_study_json_records_its_turbine_its_wind_and_the_software(tmp_path):
    turbine = tmp_path / "t.toml"
    turbine.write_text("air_density = 1.2\n")
    toml = tmp_path / "s.toml"
    toml.write_text(f'[study]\nname = "s"\nsamples = 2\nduration_s = 1\nseed = 17\n[[controllers]]\nkind = "ibc"\n'
                    f'[turbine]\nbase = "{turbine}"\n"tower.damping" = 1.0e5\n'
                    '"generator.rated_power" = {{dist = "uniform", low = 4.5e6, high = 5.0e6}}\n'.replace("{{", "{")
                    .replace("}}", "}"))
    study = st.load_study(toml)
    st.run_study(study, tmp_path / "run", progress=False, max_chunks=0)
    p = json.loads((tmp_path / "run" / "study.json").read_text())["provenance"]
    assert p["turbine"]["file"] == str(turbine.resolve()) and p["turbine"]["sha256"] == _sha(turbine)
    assert p["turbine"]["differs"] == {"air_density": 1.2, "tower.damping": 1.0e5}
    assert set(p["turbine"]["randomised"]) == {"generator.rated_power"}
    assert p["wind"]["generator"] == "spectral" and p["wind"]["seed"] == 17
    _software_is_recorded(p)


def test_the_commit_is_none_outside_a_git_checkout(tmp_path):
    assert provenance.git_commit(tmp_path) is None
    (tmp_path / ".git").write_text("gitdir: /nonexistent\n")  # a broken checkout: no failure either
    assert provenance.git_commit(tmp_path) is None
