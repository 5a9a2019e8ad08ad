"""Monte Carlo studies: resumable chunks, chunk-size independence, CRN, statistics, bad files."""

import dataclasses
import json

import jax

import numpy as np
import pandas as pd
import pytest

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib
from scipy import stats

from jaxwind import analysis
from jaxwind import study as st
from jaxwind.cli import main

BASE = """
[study]
name = "t"
samples = {samples}
chunk_size = {chunk}
duration_s = {duration}
eval_start_s = 2
seed = 3
{extra}

[[controllers]]
kind = "ibc"

[[controllers]]
kind = "ibc"
label = "ibc-soft"
kp = 2.0
ki = 0.5

[inputs]
wind_speed = {{dist = "uniform", low = 15, high = 21}}
turbulence = {{dist = "choice", values = ["A", "B", "C"]}}
fault_kind = {{dist = "choice", values = ["none", "PW", "HL", "HAC"]}}
fault_onset_s = {{dist = "uniform", low = 1, high = 4}}
fault_duration_s = 3
bias_deg = {{dist = "normal", mean = 0, std = 1}}
effectiveness = {{dist = "uniform", low = 0.6, high = 1.0}}

[thresholds]
max_overspeed = 0.01
C3 = 30000
"""


def study(tmp_path, samples=24, chunk=8, duration=6, extra="", name="s.toml"):
    f = tmp_path / name
    f.write_text(BASE.format(samples=samples, chunk=chunk, duration=duration, extra=extra))
    return st.load_study(f)


def test_interrupted_study_resumes_to_the_same_results(tmp_path):
    s = study(tmp_path)
    full = st.run_study(s, tmp_path / "full", progress=False)
    part = st.run_study(s, tmp_path / "part", progress=False, max_chunks=2)
    assert part is None and len(list((tmp_path / "part" / "chunks").glob("*.parquet"))) == 2
    resumed = st.run_study(s, tmp_path / "part", progress=False)
    a, b = pd.read_parquet(full), pd.read_parquet(resumed)
    pd.testing.assert_frame_equal(a, b)
    assert len(a) == 2 * 24 and {"del_shaft_torque", "del_tower_base_moment", "C1", "C2", "C3"} <= set(a)
    assert (a.del_shaft_torque > 0).all() and (a.del_tower_base_moment > 0).all()


def test_a_different_study_cannot_resume_into_the_same_folder(tmp_path):
    st.run_study(study(tmp_path), tmp_path / "o", progress=False, max_chunks=1)
    other = study(tmp_path, duration=8, name="other.toml")
    with pytest.raises(ValueError, match="different study"):
        st.run_study(other, tmp_path / "o", progress=False)


def test_chunk_sizes_64_and_256_give_identical_rows(tmp_path):
    s64 = dataclasses.replace(study(tmp_path, samples=300, chunk=64, duration=4, name="a.toml"), loads=False)
    s256 = dataclasses.replace(study(tmp_path, samples=300, chunk=256, duration=4, name="b.toml"), loads=False)
    a = pd.read_parquet(st.run_study(s64, tmp_path / "c64", progress=False))
    b = pd.read_parquet(st.run_study(s256, tmp_path / "c256", progress=False))
    pd.testing.assert_frame_equal(a, b)
    assert a["sample"].nunique() == 300


def test_controllers_see_identical_sampled_inputs(tmp_path):
    s = study(tmp_path)
    df = pd.read_parquet(st.run_study(s, tmp_path / "o", progress=False))
    inputs = [c for c in st.INPUTS if c in df] + ["sample"]
    a = df[df.controller == "ibc"][inputs].reset_index(drop=True)
    b = df[df.controller == "ibc-soft"][inputs].reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    # and the same wind model (same turbine ids, hence the same wind and noise keys)
    rows = st.sample_inputs(s).iloc[:8]
    _, _, wa, fa, _ = st.build_inputs(s, rows, s.controllers[0])
    _, _, wb, fb, _ = st.build_inputs(s, rows, s.controllers[1])
    for x, y in zip(jax.tree_util.tree_leaves((wa, fa)), jax.tree_util.tree_leaves((wb, fb))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # the controllers really differ
    assert not np.allclose(df[df.controller == "ibc"].C1.to_numpy(), df[df.controller == "ibc-soft"].C1.to_numpy())


def test_statistics_match_pandas_and_scipy():
    rng = np.random.default_rng(0)
    n = 400
    df = pd.DataFrame({
        "controller": np.repeat(["a", "b"], n), "sample": np.tile(np.arange(n), 2),
        "fault_kind": np.tile(rng.choice(["none", "PW"], n), 2),
        "C1": np.concatenate([rng.lognormal(-6, 0.5, n), rng.lognormal(-6.2, 0.5, n)]),
        "flagged": False,
    })
    summ = analysis.summarize(df, ["C1"])
    for (c, k), g in pd.concat([df, df.assign(fault_kind="all")]).groupby(["controller", "fault_kind"]):
        row = summ[(summ.controller == c) & (summ.fault_kind == k)].iloc[0]
        assert row["mean"] == pytest.approx(g.C1.mean())
        assert row["std"] == pytest.approx(g.C1.std())
        for p in (5, 50, 95, 99):
            assert row[f"p{p}"] == pytest.approx(g.C1.quantile(p / 100))
    exc = analysis.exceedance(df, {"C1": 0.003})
    for _, row in exc.iterrows():
        g = df if row.fault_kind == "all" else df[df.fault_kind == row.fault_kind]
        g = g[g.controller == row.controller]
        k = int((g.C1 > 0.003).sum())
        ci = stats.binomtest(k, len(g)).proportion_ci(method="wilson")
        assert row.exceed == k and row.ci_low == pytest.approx(ci.low) and row.ci_high == pytest.approx(ci.high)
    pairs = analysis.paired_differences(df, ["C1"], n_boot=4000)
    allp = pairs[pairs.fault_kind == "all"].iloc[0]
    d = df[df.controller == "b"].C1.to_numpy() - df[df.controller == "a"].C1.to_numpy()
    assert allp.mean_difference == pytest.approx(d.mean())
    se = d.std(ddof=1) / np.sqrt(n)
    assert allp.ci_low == pytest.approx(d.mean() - 1.96 * se, abs=0.25 * se)
    assert allp.ci_high == pytest.approx(d.mean() + 1.96 * se, abs=0.25 * se)


def test_flagged_runs_count_as_exceedances_and_are_counted():
    df = pd.DataFrame({"controller": "a", "sample": range(10), "fault_kind": "none",
                       "C3": [1.0] * 10, "flagged": [True, True] + [False] * 8})
    e = analysis.exceedance(df, {"C3": 5.0})
    assert e[e.fault_kind == "all"].exceed.iloc[0] == 2
    assert analysis.flag_counts(df).query("fault_kind == 'all'").flagged.iloc[0] == 2


def test_latin_hypercube_stratifies_every_input(tmp_path):
    s = study(tmp_path, samples=50, extra='sampling = "lhs"')
    t = st.sample_inputs(s)
    u = (t.wind_speed.to_numpy() - 15) / 6
    assert sorted(np.floor(u * 50).astype(int)) == list(range(50))
    assert set(t.fault_kind) <= {"none", "PW", "HL", "HAC"} and t.effectiveness.between(0.6, 1.0).all()


@pytest.mark.parametrize("patch, match", [
    (("samples = 24", "samples = 0"), "study.samples must lie in \\[1, 1e8\\]"),
    (("samples = 24", "samples = 'many'"), "study.samples must be of type int"),
    (("[inputs]", "[inputs]\nwind_sped = 3"), "unknown input 'inputs.wind_sped'"),
    (("low = 15, high = 21", "low = 21, high = 15"), "inputs.wind_speed: needs low < high"),
    (("low = 0.6, high = 1.0", "low = 0.6, high = 1.5"), "inputs.effectiveness: value 1.5 outside"),
    (('"none", "PW"', '"none", "XX"'), "inputs.fault_kind: 'XX' is not one of"),
    (('kind = "ibc"\nlabel', 'kind = "lqr"\nlabel'), "unknown controller kind 'lqr'; registered"),
    (("kp = 2.0", "kpp = 2.0"), "unknown field 'kpp'"),
    (("[thresholds]", "[threshold]"), "unknown section"),
    (("[thresholds]", "[torque]\nfilter = 1\n[thresholds]"), "torque: unknown field 'filter'"),
    (("[thresholds]", "[torque]\nlaw = 'constant-speed'\n[thresholds]"), "field law must be one of"),
    (("[thresholds]", "[torque]\nfilter_hz = -1\n[thresholds]"), "field filter_hz must be finite"),
    (("[thresholds]", "[torque]\nregions = 1\n[thresholds]"), "torque.regions must be true/false"),
    (("kp = 2.0", "gain_schedule = 'yes'"), "gain_schedule must be true or false"),
    (("duration_s = 6", "duration_s = 6.005"), "duration_s must be a positive whole multiple"),
])
def test_malformed_study_file_is_a_clear_error_and_writes_nothing(tmp_path, patch, match, capsys):
    text = BASE.format(samples=24, chunk=8, duration=6, extra="").replace(*patch)
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        st.load_study(f)
    out = tmp_path / "out"
    assert main(["mc", str(f), "--out", str(out), "--no-progress"]) == 2
    assert not out.exists()
    assert "Traceback" not in capsys.readouterr().err


def test_torque_table_and_controller_options_reach_the_engine(tmp_path):
    """[torque] and the IBC's options in a study file give the runs of the same settings in Python."""
    import jaxwind as jw

    extra = 'samples_note = 0'
    text = BASE.format(samples=4, chunk=4, duration=6, extra="").replace(
        "kp = 2.0\nki = 0.5", 'speed_filter_hz = "none"\ngain_schedule = false').replace(
        "[thresholds]", '[torque]\nlaw = "constant-torque"\nfilter_hz = 2.0\n\n[thresholds]')
    del extra
    f = tmp_path / "t.toml"
    f.write_text(text)
    s = st.load_study(f)
    assert s.torque_controller() == jw.TorqueController(law="constant-torque", filter_hz=2.0)
    assert s.controllers[1].build() == jw.IBC.paper()
    df = pd.read_parquet(st.run_study(dataclasses.replace(s, loads=False), tmp_path / "o", progress=False))
    rows = st.sample_inputs(s)
    ctrl, torque, wind, faults, _ = st.build_inputs(s, rows, s.controllers[1])
    r = jw.simulate(ctrl, wind, torque=torque, faults=faults, key=s.seed, turbine_ids=rows.wind_seed.to_numpy(),
                    config=jw.SimConfig(duration_s=6.0, eval_start_s=2.0))
    np.testing.assert_allclose(df[df.controller == "ibc-soft"].C1.to_numpy(), r.metrics["C1"], rtol=1e-6)
    # constant torque in full load: the power follows the speed, so C1 is not the constant-power one
    default = dataclasses.replace(s, torque=())
    d2 = pd.read_parquet(st.run_study(dataclasses.replace(default, loads=False), tmp_path / "d", progress=False))
    assert not np.allclose(df.C1.to_numpy(), d2.C1.to_numpy())


def test_mc_and_report_commands(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(BASE.format(samples=8, chunk=8, duration=6, extra=""))
    assert main(["mc", str(f), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    assert main(["report", str(tmp_path / "o")]) == 0
    html = (tmp_path / "o" / "report.html").read_text()
    assert "data:image/png;base64," in html and "Exceedance" in html
    md = (tmp_path / "o" / "report.md").read_text()
    assert "Paired differences" in md and "ibc-soft" in md
    assert json.loads((tmp_path / "o" / "study.json").read_text())["samples"] == 8


def test_damage_equivalent_load_of_known_histories():
    from jaxwind.loads import damage_equivalent_load

    # k full sine cycles of amplitude A: k cycles of range 2A, so DEL over n_eq = k cycles is 2A
    t = np.linspace(0, 2 * np.pi * 20, 20 * 64 + 1)
    assert damage_equivalent_load(3.0 * np.sin(t), m=4, n_eq=20) == pytest.approx(6.0, rel=0.02)
    # a ramp is one half cycle of its range; a smooth hump two half cycles
    assert damage_equivalent_load(np.linspace(0, 2, 50), m=4, n_eq=1) == pytest.approx((0.5 * 2**4) ** 0.25)
    hump = np.sin(np.linspace(0, np.pi, 50))
    assert damage_equivalent_load(hump, m=4, n_eq=1) == pytest.approx((2 * 0.5) ** 0.25, rel=1e-3)
    assert damage_equivalent_load(np.ones(10), m=4, n_eq=1) == 0.0


def test_the_readme_study_file_is_valid():
    """The study file the README shows parses and names what it says."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = text.split("```toml\n", 1)[1].split("```", 1)[0]
    s = st.parse_study(tomllib.loads(block), "README.md")
    assert [c.label for c in s.controllers] == ["ibc", "ibc-paper", "adaptive-pid"]
    assert s.controllers[1].build().speed_filter_hz is None and not s.controllers[1].build().gain_schedule
    assert s.torque_controller().filter_hz == 1.0 and s.torque_controller().regions


def test_a_flagged_row_has_nan_criteria_and_the_report_counts_causes(tmp_path):
    """Below rated the paper's adaptive law winds up and reverses sign: those rows have NaN criteria
    and DELs; the anti-windup variant (named in the study file) keeps its criteria."""
    text = """
[study]
samples = 4
chunk_size = 4
duration_s = 40
seed = 5

[[controllers]]
kind = "adaptive-pid"

[[controllers]]
kind = "adaptive-pid"
label = "aw"
variant = "antiwindup+xi-deadzone"

[inputs]
wind_speed = {dist = "uniform", low = 8, high = 10}
turbulence = "B"

[loads]
sample_s = 0.1
"""
    f = tmp_path / "flag.toml"
    f.write_text(text)
    s = st.load_study(f)
    assert s.controllers[1].build().antiwindup and s.controllers[1].build().xi_deadzone == 0.4
    df = pd.read_parquet(st.run_study(s, tmp_path / "o", progress=False))
    paper, aw = df[df.controller == "adaptive-pid"], df[df.controller == "aw"]
    assert paper.flagged.all() and (paper.flag_code == 6).all()
    for k in ("C1", "C2", "C3", "gen_speed_rms_error", "del_shaft_torque", "del_tower_base_moment"):
        assert paper[k].isna().all() and aw[k].notna().all(), k
    counts = analysis.flag_counts(df)
    row = counts[(counts.controller == "adaptive-pid") & (counts.fault_kind == "all")].iloc[0]
    assert row["sign reversal"] == 4 and row.flagged == 4 and row.share == 1.0 and row.ci_low > 0.4
    assert main(["report", str(tmp_path / "o")]) == 0
    assert "sign reversal" in (tmp_path / "o" / "report.md").read_text()
    bad = text.replace('variant = "antiwindup+xi-deadzone"', 'variant = "fast"')
    f.write_text(bad)
    with pytest.raises(ValueError, match="variant must be one of"):
        st.load_study(f)
