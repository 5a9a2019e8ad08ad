"""``jaxwind report`` and ``jaxwind.analysis`` trust nothing they have not checked (issue 36):
``results.parquet`` is checked against the study's fingerprint and the digest it was written with;
a changed file (a column removed, a value edited, flags cleared, rows duplicated, a CSV under that
name) is rebuilt from the verified chunks, or refused with one line naming it."""

import shutil

import numpy as np
import pandas as pd
import pytest

from jaxwind import analysis
from jaxwind.cli import main

STUDY = """
[study]
name = "trust"
samples = 4
chunk_size = 2
duration_s = 2
seed = 9

[[controllers]]
kind = "ibc"

[[controllers]]
kind = "fixed-pitch"
label = "stuck"
pitch_deg = 0.0

[inputs]
wind_speed = 24
turbulence = "off"
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("trust")
    (base / "trust.toml").write_text(STUDY)
    out = base / "run"
    assert main(["mc", str(base / "trust.toml"), "--out", str(out), "--no-progress"]) == 0
    df = pd.read_parquet(out / "results.parquet")
    assert df[df.controller == "stuck"].flagged.all() and not df[df.controller == "ibc"].flagged.any()
    return out


def _copy(run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(run, out)
    return out


def _damage_column_removed(df):
    return df.drop(columns=["C1"])


def _damage_c1_halved(df):
    return df.assign(C1=df.C1 / 2)


def _damage_flags_cleared(df):
    return df.assign(flagged=False)


def _damage_rows_duplicated(df):
    return pd.concat([df, df], ignore_index=True)


DAMAGES = [_damage_column_removed, _damage_c1_halved, _damage_flags_cleared, _damage_rows_duplicated]


@pytest.mark.parametrize("damage", DAMAGES, ids=[d.__name__[8:] for d in DAMAGES])
def test_a_changed_results_file_is_rebuilt_from_the_chunks(run, tmp_path, capsys, damage):
    out = _copy(run, tmp_path)
    truth = pd.read_parquet(run / "results.parquet")
    damage(truth.copy()).to_parquet(out / "results.parquet")  # as a user's pandas would write it back
    df, notes = analysis.read_results_checked(out)
    assert not damage(truth.copy()).equals(truth)
    pd.testing.assert_frame_equal(df, truth)
    assert len(notes) == 1 and "results.parquet is not what the run wrote" in notes[0] and "rebuilt" in notes[0]
    pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet"), truth)  # written again
    damage(truth.copy()).to_parquet(out / "results.parquet")
    with pytest.warns(RuntimeWarning, match="rebuilt from its"):  # said at once too, not only in the report
        assert main(["report", str(out)]) == 0
    summary = pd.read_csv(out / "summary.csv")
    c1 = summary[(summary.figure == "C1") & (summary.fault_kind == "all") & (summary.controller == "ibc")]
    assert c1["mean"].iloc[0] == pytest.approx(truth[truth.controller == "ibc"].C1.mean(), rel=1e-12)
    flags = analysis.flag_counts(analysis.read_results(out))
    assert flags[(flags.controller == "stuck") & (flags.fault_kind == "all")].flagged.iloc[0] == 4
    assert "rebuilt from its" in (out / "report.md").read_text()


def test_a_csv_under_the_name_is_rebuilt_or_refused_with_its_own_message(run, tmp_path, capsys):
    out = _copy(run, tmp_path)
    truth = pd.read_parquet(run / "results.parquet")
    truth.to_csv(out / "results.parquet", index=False)
    df, notes = analysis.read_results_checked(out)
    pd.testing.assert_frame_equal(df, truth)
    assert "is not a readable Parquet file" in notes[0]
    # without the chunks to rebuild it: one line naming the file, no plugin traceback
    truth.to_csv(out / "results.parquet", index=False)
    (out / "chunks" / "ibc__000001.parquet").unlink()
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(out / "results.parquet") in err, err
    assert "is not a readable Parquet file" in err and "chunk ibc__000001.parquet is missing" in err
    assert "plugin" not in err and "Traceback" not in err


def test_a_changed_file_without_its_chunks_is_refused(run, tmp_path, capsys):
    out = _copy(run, tmp_path)
    truth = pd.read_parquet(run / "results.parquet")
    truth.assign(C1=truth.C1 / 2).to_parquet(out / "results.parquet")
    chunk = out / "chunks" / "ibc__000000.parquet"
    pd.read_parquet(chunk).assign(C1=0.0).to_parquet(chunk)  # an edited chunk does not pass either
    with pytest.raises(ValueError, match=r"results.parquet carries no digest .* its chunks cannot check it "
                                         r"\(chunk ibc__000000.parquet is not this run's"):
        analysis.read_results(out)
    # a file with its digest that does not match it, the same
    from jaxwind.study import runner

    runner._write_results(out, truth.assign(C1=truth.C1 / 2), "another run")
    with pytest.raises(ValueError, match=r"results.parquet was written by another run .* its chunks cannot rebuild it"):
        analysis.read_results(out)


def test_the_untouched_results_are_read_as_written(run, tmp_path):
    out = _copy(run, tmp_path)
    stamp = (out / "results.parquet").stat().st_mtime_ns
    df, notes = analysis.read_results_checked(out)
    assert notes == [] and (out / "results.parquet").stat().st_mtime_ns == stamp
    assert np.isfinite(df[df.controller == "ibc"].C1).all() and len(df) == 8
