"""Shared CLI helpers."""

from sagmcs.cli.common import print_rows


def test_print_rows_prints_title_columns_and_every_row(capsys):
    print_rows("a title", ("name", "value"), (("x", "1.00"), ("y", "2.00")))
    out = capsys.readouterr().out
    assert "a title" in out and "name" in out and "value" in out
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines()
             if line.startswith("│")]
    assert cells == [["x", "1.00"], ["y", "2.00"]]


def test_training_status_shows_the_latest_evaluation_even_after_the_last_record():
    from sagmcs.cli.common import TrainingStatus
    status = TrainingStatus()
    row = {"episode": 38, "env_steps_per_s": 1234.0, "updates_per_s": 7.25, "eval_cfe": None,
           "alpha": 0.0115, "evaluation": None}
    assert status(row) == "1,234 env steps/s  7.2 upd/s  eval CFE –  α 0.0115"
    assert status({**row, "episode": 40, "eval_cfe": 0.087}).endswith("eval CFE 0.087  α 0.0115")
    final = {"episode": 40, "env_steps": 400, "updates": 281,
             "evaluation": {"cfe": {"mean": 0.155}}}
    assert status(final) == "1,234 env steps/s  7.2 upd/s  eval CFE 0.155  α 0.0115"
    assert status({**row, "restarts": {"total": 2}}).endswith("α 0.0115  restarts 2")


def test_a_bad_argument_is_one_line_and_exit_2_without_the_usage_block(capsys):
    import pytest
    from sagmcs.cli import build_parser
    for argv, where in ((["train", "--serial", "--episodes", "0"],
                         "sagmcs train: error: argument --episodes"),
                        (["evaluate", "--policy", "nosuch"],
                         "sagmcs evaluate: error: argument --policy"),
                        (["nosuchcmd"], "sagmcs: error: argument command")):
        with pytest.raises(SystemExit) as stop:
            build_parser().parse_args(argv)
        err = capsys.readouterr().err
        assert stop.value.code == 2 and err.startswith(where) and err.count("\n") == 1, err
    with pytest.raises(SystemExit) as stop:                  # --help still shows the usage
        build_parser().parse_args(["train", "--help"])
    assert stop.value.code == 0 and "usage: sagmcs train" in capsys.readouterr().out


def test_the_metrics_table_fits_eight_columns_in_120_characters():
    from rich.console import Console

    from sagmcs.cli.common import metrics_table
    stats = {"reward": {"mean": -3253.875, "std": 1626.95},
             "drained_share": {"mean": 0.5, "std": 0.25},
             "station_visits": {"mean": 1.438, "std": 0.187},
             **{k: {"mean": 0.376, "std": 0.188} for k in ("cfe", "coverage", "fairness", "energy")}}
    out = Console(width=120, record=True)
    out.print(metrics_table("a title", [("ms-SDRGN", stats), ("greedy", stats)]))
    rows = [line for line in out.export_text().splitlines() if line.startswith("│")]
    assert len(rows) == 2 and "-3253.9±1627.0" in rows[0] and "0.376±0.188" in rows[0], rows


def test_an_output_file_that_is_a_directory_or_of_another_format_is_refused_at_once(capsys,
                                                                                   tmp_path):
    """Every flag that names a file to write: refused while parsing, not after the command's work
    (a soak of hours, a rollout, an export), when it is a directory or its suffix is not the
    format written."""
    import pytest
    from services.cli import build_parser
    gif, png = tmp_path / "d.gif", tmp_path / "d.png"
    gif.mkdir()
    png.mkdir()
    cases = [(["render", "--policy", "greedy", "--out", str(gif)], "--out", gif),
             (["export", "--checkpoint", "x.pt", "--out", str(tmp_path)], "--out", tmp_path),
             (["plot", "--run-dir", ".", "--out", str(png)], "--out", png),
             (["env", "rollout", "--render", str(gif)], "--render", gif),
             (["bench", "soak", "--plot", str(png)], "--plot", png),
             (["experiment", "report", ".", "--marl-eval", str(tmp_path)], "--marl-eval",
              tmp_path)]
    for argv, flag, folder in cases:
        with pytest.raises(SystemExit) as stop:
            build_parser().parse_args(argv)
        err = capsys.readouterr().err
        assert stop.value.code == 2 and err.count("\n") == 1, err
        assert f"argument {flag}: {folder} is a directory; expected a file path" in err, err
    for argv, flag, expected in ((["render", "--policy", "greedy", "--out", "e.txt"], "--out",
                                  ".gif"),
                                 (["plot", "--run-dir", ".", "--out", "c.gif"], "--out", ".png"),
                                 (["env", "rollout", "--render", "e.png"], "--render", ".gif"),
                                 (["bench", "soak", "--plot", "m.svg"], "--plot", ".png")):
        with pytest.raises(SystemExit) as stop:
            build_parser().parse_args(argv)
        err = capsys.readouterr().err
        assert stop.value.code == 2 and f"argument {flag}: expected a {expected} path" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.gif", "d.png"]


def test_a_negative_gpu_share_is_refused_while_parsing(capsys, tmp_path):
    import pytest
    from services.cli import build_parser
    for value in ("-1", "nan", "x"):
        with pytest.raises(SystemExit) as stop:
            build_parser().parse_args(["experiment", "run", "table1", "--preset", "tiny",
                                       "--gpus-per-trial", value, "--out", str(tmp_path / "e")])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and err.count("\n") == 1 and "--gpus-per-trial" in err, err
    assert list(tmp_path.iterdir()) == []


def test_an_int_list_refuses_an_empty_item():
    import argparse
    import pytest
    from sagmcs.cli.common import int_list
    assert int_list("16,64") == [16, 64] and int_list("4") == [4]
    for text in ("4,,8", "4,", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            int_list(text)
