"""The report against hostile results (issue 26, item 6): names that flatten alike or run long, records that are
not valid (a non-rigid transform, a rotation error of 1e308), thousands of problems."""

import json

import numpy as np
import pytest

from regpipe import SpecError
from regpipe.bench import plots
from regpipe.bench.config import MAX_NAME_LENGTH, parse_config
from regpipe.bench.report import MAX_PICTURED, build_report
from regpipe.record import RecordError, RunRecord

from test_report import _record


@pytest.mark.parametrize("a, b", [("a/b", "a_b"), ("bünny", "bänny"), ("x" * 300, "x" * 299 + "y"), ("a.", "a")])
def test_names_that_flatten_alike_get_files_of_their_own(a, b):
    assert plots.slug(a) != plots.slug(b)
    for name in (a, b):
        assert len(plots.slug(name)) <= plots.SLUG_LENGTH and all(c.isascii() for c in plots.slug(name))


def test_plain_names_keep_their_file_names():
    assert plots.slug("bunny") == "bunny" and plots.slug("scans-bun045_bun000.v2") == "scans-bun045_bun000.v2"


def test_a_name_too_long_for_a_file_is_refused_when_the_config_is_read():
    config = {"problems": [{"name": "p" * 300, "dataset": "stanford-bunny"}],
              "pipelines": {"icp": {"registrar": "icp"}}}
    with pytest.raises(SpecError, match=rf"name.*at most {MAX_NAME_LENGTH} characters \(this one has 300\)"):
        parse_config(config)


@pytest.mark.parametrize("key, value, fragment", [
    ("transform", [[2.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "transform must be a rigid 4 x 4"),
    ("rotation_error_deg", 1e308, "rotation_error_deg must be an angle of 0 to 180 degrees"),
    ("initial_rotation_deg", 400.0, "initial_rotation_deg must be an angle"),
])
def test_records_that_cannot_be_are_refused(key, value, fragment):
    data = _record("p").to_dict()
    data[key] = value
    with pytest.raises(RecordError, match=fragment):
        RunRecord.from_dict(data)


@pytest.mark.slow  # a report with its figures
def test_bad_lines_are_left_out_of_the_report_and_said_with_file_and_line(tmp_path):
    good = [_record("iterative", history=True).to_dict(), _record("adapter").to_dict()]
    bent = dict(good[1], pipeline="bent", transform=[[2.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    wild = dict(good[1], pipeline="wild", rotation_error_deg=1e308)
    huge = dict(good[0], pipeline="slowest", history=[dict(good[0]["history"][0], elapsed_s=1e308)])
    lines = [json.dumps(r) for r in (good[0], bent, good[1], wild, huge)]  # the last: a time no clock measures
    (tmp_path / "results.jsonl").write_text("\n".join(lines) + "\n")
    skipped = []
    rows = build_report(tmp_path, skipped)
    path = tmp_path / "results.jsonl"
    assert [line.split(": not a task record")[0] for line in skipped] == [f"{path}:2", f"{path}:4", f"{path}:5"]
    assert "history[0].elapsed_s must be a number of seconds from 0 to 1e9" in skipped[2]
    assert {r["pipeline"] for r in rows} == {"iterative", "adapter"}
    page = (tmp_path / "report.html").read_text()
    assert "3 lines of results.jsonl left out:" in page and f"{path}:4: not a task record" in page


@pytest.mark.slow  # a report with its figures
def test_thousands_of_problems_picture_the_first_few(tmp_path):
    records = []
    for i in range(MAX_PICTURED + 30):
        data = _record("iterative", history=True).to_dict()
        records.append(json.dumps(dict(data, problem=f"p{i:03d}")))
    (tmp_path / "results.jsonl").write_text("\n".join(records) + "\n")
    rows = build_report(tmp_path)
    assert len(rows) == MAX_PICTURED + 30  # the table holds every problem
    pictures = sorted(p.name for p in tmp_path.glob("convergence_*.png"))
    assert pictures == [f"convergence_p{i:03d}.png" for i in range(MAX_PICTURED)]
    assert (f"the first {MAX_PICTURED} of the {MAX_PICTURED + 30} problems by name"
            in (tmp_path / "report.html").read_text())


def test_the_cli_warns_of_skipped_lines(tmp_path):
    from regpipe.cli import main

    good = _record("iterative", history=True).to_dict()
    (tmp_path / "results.jsonl").write_text(json.dumps(good) + "\n" + json.dumps(dict(good, rotation_error_deg=-1)) + "\n")
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["report", str(tmp_path)]) == 0
    assert f"regpipe: warning: skipped {tmp_path / 'results.jsonl'}:2: not a task record (rotation_error_deg" in err.getvalue()
