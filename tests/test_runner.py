"""The chunk runner keeps a run folder right: verified chunks, atomic writes, one writer at a time."""

import errno
import json
import shutil

import pandas as pd
import pytest

from jaxwind import study as st
from jaxwind.cli import main

STUDY = """
[study]
name = "r"
samples = 12
chunk_size = 4
duration_s = 4
eval_start_s = 1
seed = 1
[[controllers]]
kind = "ibc"
[[controllers]]
kind = "ibc"
label = "{label}"
kp = 2.0
[inputs]
wind_speed = {{dist = "uniform", low = 15, high = 21}}
fault_kind = {{dist = "choice", values = ["none", "HL"]}}
fault_onset_s = 1
[loads]
enabled = false
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    f = d / "s.toml"
    f.write_text(STUDY.format(label="soft"))
    s = st.load_study(f)
    return s, pd.read_parquet(st.run_study(s, d / "o", progress=False)), d / "o"


def copy(ref_dir, tmp_path):
    out = tmp_path / "o"
    shutil.copytree(ref_dir, out)
    (out / "results.parquet").unlink()
    return out


def test_a_swapped_or_truncated_chunk_is_detected_and_recomputed(reference, tmp_path, capsys):
    s, df, ref_dir = reference
    out = copy(ref_dir, tmp_path)
    chunks = out / "chunks"
    shutil.copy(chunks / "ibc__000001.parquet", chunks / "ibc__000000.parquet")  # another chunk's rows
    t = pd.read_parquet(chunks / "soft__000002.parquet").iloc[:2]  # cut to 2 of its 4 rows
    t.to_parquet(chunks / "soft__000002.parquet", index=False)
    with pytest.warns(RuntimeWarning, match="does not belong to this run"):
        again = pd.read_parquet(st.run_study(s, out, progress=False))
    pd.testing.assert_frame_equal(again, df)
    assert not again.duplicated(["controller", "sample"]).any() and len(again) == 24
    # a bad chunk found when collecting is refused, never merged
    shutil.copy(chunks / "ibc__000001.parquet", chunks / "ibc__000000.parquet")
    with pytest.raises(ValueError, match="is not chunk 0 of 'ibc' in this run"):
        st.collect_results(s, out)


def test_chunks_without_a_study_json_are_refused_with_a_way_out(reference, tmp_path):
    s, _, ref_dir = reference
    out = copy(ref_dir, tmp_path)
    (out / "study.json").unlink()
    with pytest.raises(ValueError, match="chunk files but no study.json.*remove"):
        st.run_study(s, out, progress=False)
    (out / "study.json").write_text("{")
    with pytest.raises(ValueError, match="study.json is unreadable"):
        st.run_study(s, out, progress=False)


def test_a_changed_study_in_the_same_folder_is_refused_but_thresholds_are_not_part_of_it(reference, tmp_path):
    import dataclasses

    s, df, ref_dir = reference
    out = copy(ref_dir, tmp_path)
    with pytest.raises(ValueError, match="different study"):
        st.run_study(dataclasses.replace(s, seed=2), out, progress=False)
    again = st.run_study(dataclasses.replace(s, thresholds={"C1": 0.5}), out, progress=False)  # nothing to run
    pd.testing.assert_frame_equal(pd.read_parquet(again), df)
    assert json.loads((out / "study.json").read_text())["thresholds"] == {"C1": 0.5}


@pytest.mark.parametrize("label", ["../../escape", "a/b", "..", ".hidden", ""])
def test_a_label_must_be_a_plain_name(tmp_path, label):
    f = tmp_path / "s.toml"
    f.write_text(STUDY.format(label=label))
    with pytest.raises(ValueError, match="label must be a plain name"):
        st.load_study(f)


def test_a_second_writer_is_refused_while_the_folder_is_locked(reference, tmp_path):
    from filelock import FileLock

    s, _, ref_dir = reference
    out = copy(ref_dir, tmp_path)
    with FileLock(str(out / ".lock")):
        with pytest.raises(ValueError, match="another jaxwind process is writing"):
            st.run_study(s, out, progress=False)
    assert st.run_study(s, out, progress=False) is not None


def test_a_full_disk_leaves_the_run_resumable_with_identical_rows(reference, tmp_path, monkeypatch):
    from jaxwind import _io

    s, df, _ = reference
    real = _io.atomic_write
    calls = {"n": 0}

    def full_after_two_chunks(path, write):
        if "chunks" in str(path):
            calls["n"] += 1
            if calls["n"] > 2:
                def fail(tmp):
                    write(tmp)
                    raise OSError(errno.ENOSPC, "No space left on device")
                return real(path, fail)
        return real(path, write)

    monkeypatch.setattr(_io, "atomic_write", full_after_two_chunks)
    with pytest.raises(OSError, match="no space left on the device while writing .*finished files are kept"):
        st.run_study(s, tmp_path / "o", progress=False)
    chunks = sorted(p.name for p in (tmp_path / "o" / "chunks").iterdir())
    # the first two chunks of the run (chunk by chunk: both controllers of chunk 0), no temporary file left
    assert chunks == ["ibc__000000.parquet", "soft__000000.parquet"]
    monkeypatch.setattr(_io, "atomic_write", real)
    pd.testing.assert_frame_equal(pd.read_parquet(st.run_study(s, tmp_path / "o", progress=False)), df)


def test_cli_commands_given_an_output_path_that_is_a_file_exit_2_with_one_line(reference, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    f = tmp_path / "s.toml"
    f.write_text(STUDY.format(label="soft"))
    for argv in (["simulate", "--duration", "1", "--out", str(blocker)],
                 ["simulate", "--duration", "1", "--out", str(blocker / "under")],
                 ["demo", "--out", str(blocker)],
                 ["modes", "--wind-speed", "18", "--out", str(blocker)],
                 ["mc", str(f), "--out", str(blocker), "--no-progress"],
                 ["sweep", str(f), "--out", str(blocker), "--no-progress"],
                 ["dlc", str(f), "--out", str(blocker), "--no-progress"],
                 ["tune", str(f), "--out", str(blocker), "--no-progress"],
                 ["tune-mfo", "--out", str(blocker / "gains.json")],
                 ["report", str(blocker)]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("jaxwind: error:") and len(err.splitlines()) == 1, (argv, err)


def _children(pid):
    import os

    kids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        kids.append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return kids


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="needs /proc")
def test_sigterm_of_mc_leaves_no_child_process(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    f = tmp_path / "s.toml"
    f.write_text(STUDY.format(label="soft").replace("samples = 12", "samples = 4000").replace(
        "enabled = false", "enabled = true").replace("duration_s = 4", "duration_s = 30"))
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "jaxwind.cli", "mc", str(f), "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    kids, deadline = [], time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        kids = _children(proc.pid)  # the loads and planning run in threads: any child is a stray
        if any((out / "chunks").glob("*.parquet")):
            break
        time.sleep(0.5)
    assert proc.poll() is None, "the study should be running"
    proc.send_signal(signal.SIGTERM)
    out_text, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "rerun the same command to resume" in err and "Traceback" not in err, (proc.returncode, err[-2000:], out_text[-2000:], len(list((out / "chunks").glob("*.parquet"))))
    time.sleep(2)
    alive = [k for k in kids if os.path.exists(f"/proc/{k}") and open(f"/proc/{k}/stat").read().split()[2] != "Z"]
    assert not alive
