"""summary.csv: a cell that a spreadsheet would run as a formula is written as text; numbers stay numbers."""

import csv

from regpipe.bench.summary import COLUMNS, write_csv


def test_formula_cells_are_escaped_and_numbers_kept(tmp_path):
    crafted = {column: None for column in COLUMNS}
    crafted.update(problem='=HYPERLINK("http://example.com","click")', pipeline="+cmd|' /C calc'!A0", trials=3,
                   success_rate=-0.5, ok=2)
    plain = {column: None for column in COLUMNS}
    plain.update(problem="bunny-synthetic", pipeline="@home", trials=1, success_rate=1.0)
    write_csv([crafted, plain], tmp_path / "summary.csv")
    with open(tmp_path / "summary.csv", newline="", encoding="utf-8") as stream:
        rows = list(csv.DictReader(stream))
    assert rows[0]["problem"] == '\'=HYPERLINK("http://example.com","click")'
    assert rows[0]["pipeline"] == "'+cmd|' /C calc'!A0"
    assert rows[1]["pipeline"] == "'@home" and rows[1]["problem"] == "bunny-synthetic"
    assert rows[0]["success_rate"] == "-0.5" and rows[0]["trials"] == "3"  # a negative number is not text
    assert rows[0]["recall_rate"] == ""
