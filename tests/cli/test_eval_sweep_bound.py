"""ascsw-eval --sweep: each value is range-checked, and so is the grid they make together."""
from ascsw.cli import eval as eval_cli


def test_a_sweep_grid_too_large_is_one_message_before_any_work(tmp_path, capsys):
    windows = [str(w) for w in range(1, 401)]
    tolerances = [str(k) for k in range(400)]
    rc = eval_cli.main(["--data", str(tmp_path / "D"), "--bundle", str(tmp_path / "B"), "--sweep",
                        "--sweep-windows", *windows, "--sweep-tolerances", *tolerances, "-o", str(tmp_path / "O")])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "640,000 SW settings" in err and "--sweep-windows" in err and "at most 5,000" in err
    assert not (tmp_path / "O").exists()


def test_a_grid_within_the_bound_goes_on_to_the_data(tmp_path, capsys):
    rc = eval_cli.main(["--data", str(tmp_path / "D"), "--bundle", str(tmp_path / "B"), "--sweep",
                        "--sweep-windows", "5", "15", "--sweep-tolerances", "1", "2"])
    err = capsys.readouterr().err
    assert rc == 1 and "SW settings" not in err  # refused further on, for the missing data and bundle


def test_sweep_options_without_the_sweep_are_refused_not_ignored(tmp_path, capsys):
    rc = eval_cli.main(["--data", str(tmp_path / "D"), "--sweep-windows", "5", "15", "--sweep-kernels", "1", "1"])
    err = capsys.readouterr().err
    assert rc == 1 and "--sweep-kernels, --sweep-windows shape the SW sweep: add --sweep" in err, err
    # a corpus is scored at one SW setting: the sweep had been ignored there
    rc = eval_cli.main(["--corpus", str(tmp_path / "C"), "--bundle", str(tmp_path / "B"), "-o", str(tmp_path / "O"),
                        "--sweep", "--sweep-windows", "5"])
    err = capsys.readouterr().err
    assert rc == 1 and "--sweep, --sweep-windows do not go with --corpus" in err, err
    assert not (tmp_path / "O").exists()
