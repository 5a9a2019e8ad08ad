"""Issue 36: the messages that sent the user the wrong way name what is wrong in the user's words
(a wind CSV row with an extra field, a rotor table that misses the turbine's tip-speed ratios, a
descending --wind-speed range, the engine's field names, a switch given as a word, an output file
that is a folder)."""

import pytest

from jaxwind import cli


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxwind"), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("rows, line", [("0,12,5\n1,13\n2,14\n", 2), ("0,12\n1,13,\n2,14\n", 3)])
def test_a_wind_csv_row_with_an_extra_field_is_named(tmp_path, capsys, rows, line):
    f = tmp_path / "wind.csv"
    f.write_text("# a comment\ntime_s,wind_speed\n" + rows)
    rc, _, err = run_cli(["simulate", "--wind-file", f, "--duration", "2", "--out", tmp_path / "o"], capsys)
    msg = one_line(err)
    assert rc == 2 and f"line {line + 1} has 3 fields" in msg and "header 'time_s,wind_speed' has 2" in msg
    assert "extra field" in msg and "must be finite" not in msg


def test_a_rotor_table_that_misses_the_operating_tip_speed_ratios_says_so(tmp_path, capsys):
    f = tmp_path / "rotor.csv"
    f.write_text("tsr,pitch_deg,cp\n" + "".join(f"{t},{p},{0.02 * t - 0.001 * p:.4f}\n"
                                                for t in (1.0, 1.5, 2.0) for p in (0, 10, 30)))
    rc, _, err = run_cli(["simulate", "--rotor-table", f, "--duration", "2", "--out", tmp_path / "o"], capsys)
    msg = one_line(err)
    assert rc == 2 and "rotor table covers tip-speed ratios 1 to 2 only" in msg and "runs at 3.92 to 32.7" in msg
    assert "regions" not in msg and "wind_speed" not in msg


def test_a_descending_wind_range_is_told_to_ascend(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:  # argparse's exit
        run_cli(["modes", "--wind-speed", "30:10:1", "--out", tmp_path / "o"], capsys)
    msg = capsys.readouterr().err.strip().splitlines()[-1]
    assert e.value.code == 2 and "needs START <= STOP" in msg and "write 10:30:1" in msg and "STEP > 0" not in msg


def test_messages_use_the_option_and_the_study_field_not_the_engines_names(tmp_path, capsys):
    rc, _, err = run_cli(["simulate", "--wind-speed", "0", "--turbulence", "B", "--duration", "1", "--out",
                          tmp_path / "o"], capsys)
    msg = one_line(err)
    assert rc == 2 and msg.startswith("jaxwind: error: --wind-speed must be") and "mean_speed" not in msg
    study = tmp_path / "big.toml"
    study.write_text('[study]\nname = "big"\nsamples = 65536\nchunk_size = 65536\nduration_s = 600\n'
                     '[[controllers]]\nkind = "ibc"\n[loads]\nsample_s = 0.01\n')
    rc, _, err = run_cli(["mc", study, "--out", tmp_path / "big"], capsys)
    msg = one_line(err)
    assert rc == 2 and "record less often (loads.sample_s)" in msg and "record_every_s" not in msg
    assert not (tmp_path / "big").exists()
    # the mapping itself: whole names only, not a study field that already says where it is
    assert cli._in_user_words("mean_speed 2 m/s; study.duration_s; duration_s", "simulate") == \
        "--wind-speed 2 m/s; study.duration_s; --duration"
    assert cli._in_user_words("shorten duration_s", "mc") == "shorten study.duration_s"


@pytest.mark.parametrize("value", ["maybe", "2", "yes"])
def test_a_switch_given_as_a_word_asks_for_true_or_false(tmp_path, capsys, value):
    rc, _, err = run_cli(["simulate", "--controller", "adaptive-pid", "--set", f"freeze_xi={value}", "--duration",
                          "1", "--out", tmp_path / "o"], capsys)
    msg = one_line(err)
    assert rc == 2 and "freeze_xi must be true or false" in msg and "a number" not in msg


def test_an_openfast_output_that_is_a_folder_fails_before_the_run(tmp_path, capsys):
    out = tmp_path / "o"
    (out / "trajectory.out").mkdir(parents=True)
    rc, stdout, err = run_cli(["simulate", "--format", "openfast", "--duration", "1", "--out", out], capsys)
    msg = one_line(err)
    assert rc == 2 and "trajectory.out there is a folder" in msg and "--format openfast" in msg
    assert stdout == "" and sorted(p.name for p in out.iterdir()) == ["trajectory.out"]  # nothing ran, nothing written
