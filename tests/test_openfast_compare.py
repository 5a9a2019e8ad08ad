"""The stored OpenFAST references of ``studies/openfast_compare.py`` replayed without OpenFAST, TurbSim or
libdiscon: the stored files agree with each other and with the tables the study wrote from them, the
stored wind field gives OpenFAST's hub wind back, and jaxwind runs a short window of a stored case."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "studies" / "openfast_compare.py"


@pytest.fixture(scope="module")
def oc():
    spec = importlib.util.spec_from_file_location("openfast_compare", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["openfast_compare"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def runs(oc):
    return pd.read_csv(oc.RESULTS / "runs.csv")


@pytest.fixture(scope="module")
def stored(oc):
    """The cases with a stored OpenFAST run (the study's cases that were run)."""
    return [n for n in oc.CASES if (oc.REFERENCE / f"{n}.npz").is_file()]


def test_reference_folder(oc, stored, runs):
    ref = oc.REFERENCE
    defs = json.loads((ref / "cases.json").read_text())
    assert set(defs["cases"]) == set(oc.CASES)
    assert {"steady13", "ntm18_s1"} <= set(stored)
    assert list(dict.fromkeys(runs.case)) == stored  # every stored run compared, in the study's order
    size = sum(p.stat().st_size for p in ref.rglob("*") if p.is_file())
    assert size < 25 * 2**20, f"reference/ holds {size / 2**20:.1f} MB"
    for name in stored:
        case = oc.CASES[name]
        meta, chans, t = oc.read_reference(name)
        assert meta["case"] == name and meta["definition"] == case
        assert meta["openfast_commit"] != "unknown" and meta["rosco_commit"] != "unknown"
        assert set(oc.STORED) <= set(chans)
        assert t.size == 12000 and t[0] == pytest.approx(60.0) and t[-1] == pytest.approx(659.95)
        assert all(np.isfinite(v).all() for v in chans.values())
        if case["kind"] == "turbulent":
            assert (ref / f"{name}_wind.npz").is_file()
    for name in [n for n in ("ntm18_s1", "ntm18_s2", "steady13") if n in stored]:  # full load: rated power
        _, chans, _ = oc.read_reference(name)
        assert np.mean(chans["GenPwr"]) == pytest.approx(5000.0, rel=0.02)


def test_summary_from_runs(oc, runs):
    summary = pd.read_csv(oc.RESULTS / "summary.csv")
    again = oc.summarize(runs)
    assert list(summary.case) == list(again.case)
    assert list(dict.fromkeys(summary.case)) == list(dict.fromkeys(runs.case))
    assert set(summary.model) == set(oc.JAXWIND_MODELS)
    for col in again.columns[2:]:
        np.testing.assert_allclose(summary[col], again[col], rtol=1e-5, err_msg=col)


def test_stored_dels(oc, runs, stored):
    from jaxwind.loads import damage_equivalent_load

    of = runs[runs.model == "openfast"].set_index("case")
    for name in stored:
        _, chans, _ = oc.read_reference(name)
        series = oc.openfast_series(chans)
        for label, (q, m) in oc.DELS.items():
            col = f"del_{label}_m{m:g}"
            assert damage_equivalent_load(series[q], m, oc.N_EQ) == pytest.approx(of.loc[name, col], rel=1e-6)
        # pCrunch's binned DELs agree with jaxwind's exact ones (both models)
    assert (runs.del_check.dropna() < 0.02).all()
    assert runs.loc[runs.model != "openfast", "del_check"].notna().all()


def test_stored_field_gives_openfast_hub_wind(oc):
    """InflowWind's hub-point wind of a periodic field is the field's own hub series (from t = 0): the
    stored field (0.1 s, 0.01 m/s) gives it back; its rotor average follows AeroDyn's disk average."""
    from jaxwind.openfast import bts_hub_wind, bts_rotor_average

    name = "ntm18_s1"
    field = oc.read_stored_field(oc.REFERENCE / f"{name}_wind.npz")
    _, chans, t = oc.read_reference(name)
    hub = np.interp(t, field.time_s, bts_hub_wind(field, name))
    err = (hub - chans["Wind1VelX"])[::2]  # at the stored field's samples (every 0.1 s from 60 s)
    assert np.sqrt(np.mean(err**2)) < 0.03  # int16 counts of 0.05 m/s
    avg = np.interp(t, field.time_s, bts_rotor_average(field, oc.ROTOR_RADIUS_M, name))
    assert np.std(avg) < np.std(hub)
    assert np.corrcoef(avg, chans["RtVAvgxh"])[0, 1] > 0.8


def test_jaxwind_replays_a_short_window(oc):
    for turbine in oc.JAXWIND_MODELS.values():  # the blades through the stored field, and its rotor average
        df, info = oc.jaxwind_case("ntm18_s1", duration_s=20.0, turbine=turbine)
        assert info["wind_source"] == "stored"
        assert df.time_s.iloc[-1] == pytest.approx(20.0 - oc.DT_OUT)  # records from t = 0
        assert np.isfinite(df.to_numpy()).all()
        assert 0.8 * 5e6 < df.gen_power.mean() < 1.1 * 5e6
    with pytest.raises(TypeError, match="unknown model options"):
        oc.jaxwind_case("ntm18_s1", rotational_sampling=True)
