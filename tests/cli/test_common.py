"""Shared CLI helpers."""

from sagmcs.cli.common import print_rows


def test_print_rows_prints_title_columns_and_every_row(capsys):
    print_rows("a title", ("name", "value"), (("x", "1.00"), ("y", "2.00")))
    out = capsys.readouterr().out
    assert "a title" in out and "name" in out and "value" in out
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines()
             if line.startswith("│")]
    assert cells == [["x", "1.00"], ["y", "2.00"]]
