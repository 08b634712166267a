"""The bench report: what its page says (best pipelines, human columns, captions, notes for missing lines, one colour
per pipeline) and that it works in a real browser (headless Chromium: no console errors, every image loads, the
table sorts)."""

import json
import os
import re
import shutil

import matplotlib.colors
import pytest

from regpipe.bench import plots, run_bench
from regpipe.bench.config import parse_config
from regpipe.bench.executors import LocalExecutor
from regpipe.bench.report import best_pipelines, build_report
from regpipe.bench.summary import summarise
from regpipe.record import RunRecord

SWEEP = {
    "bench": {"trials": 3, "seed": 3},
    "problems": [
        {"name": "bunny", "dataset": "stanford-bunny", "base_sampler": "random(n=3000)", "rotation_deg": [5, 10],
         "overlap": 0.7},
        {"name": "scans", "type": "scan-pairs", "pairs": [["bun045", "bun000"]]},
    ],
    "pipelines": {
        "good": {"sampler": "random(n=1500)", "registrar": "icp-plane"},  # lengths from the data
        "poor": {"sampler": "random(n=1500)", "registrar": "icp(max_iterations=2)"},
    },
}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    config = parse_config(SWEEP)
    run_bench(config, out, LocalExecutor(workers=1, time_limit_s=120), progress=False)
    (out / "config.toml").write_text(_toml(SWEEP))
    rows = build_report(out)
    return out, rows, (out / "report.html").read_text()


def _toml(data) -> str:
    """The sweep as TOML (json values are TOML values for these keys)."""
    lines = ["[bench]"] + [f"{k} = {json.dumps(v)}" for k, v in data["bench"].items()]
    for problem in data["problems"]:
        lines += ["[[problems]]"] + [f"{k} = {json.dumps(v)}" for k, v in problem.items()]
    for name, parts in data["pipelines"].items():
        lines += [f"[pipelines.{name}]"] + [f"{k} = {json.dumps(v)}" for k, v in parts.items()]
    return "\n".join(lines) + "\n"


@pytest.mark.slow  # the sweep of `report`
def test_the_page_names_the_best_pipeline_of_each_problem(report):
    out, rows, page = report
    best = best_pipelines(rows)
    assert {problem: row["pipeline"] for problem, row in best.items()} == {"bunny": "good", "scans/bun045-bun000": "good"}
    winners = page[page.index('id="winners"'):page.index("</table>", page.index('id="winners"'))]
    assert winners.count("<b>good</b>") == 2
    for row in best.values():
        wins = round(row["success_rate"] * 3)
        assert f"{100 * row['success_rate']:.0f}% ({wins}/3)" in winners
    # marked in the full table: one starred row per problem
    table = page[page.index('id="summary"'):]
    assert table.count('<tr class="best">') == 2 and table.count("&#9733;") == 2
    overall = page[page.index('id="overall"'):page.index("</table>", page.index('id="overall"'))]
    wins = sum(round(r["success_rate"] * 3) for r in rows if r["pipeline"] == "good")
    assert wins >= 4 and f"{100 * wins / 6:.1f}% ({wins}/6)" in overall and "2 of 2" in overall
    assert overall.index("<b>good</b>") < overall.index("<b>poor</b>")  # by success


@pytest.mark.slow  # the sweep of `report`
def test_columns_are_named_with_units_and_success_is_a_percentage(report):
    _, rows, page = report
    for header in ("Rotation error [deg] median", "Translation error [% of diagonal] median",
                   "Total time [s] median, finished trials", "Total time [s] median, successful trials",
                   "Time to accuracy [s] median", "Index build [s]", "Timeouts / errors"):
        assert f"<th>{header}</th>" in page
    assert "rotation_error_deg_median" not in page  # the CSV's names stay in the CSV
    poor = next(r for r in rows if r["pipeline"] == "poor" and r["problem"] == "bunny")
    wins = round(poor["success_rate"] * 3)
    assert f"{100 * poor['success_rate']:.0f}% ({wins}/3)" in page


@pytest.mark.slow  # the sweep of `report`
def test_every_figure_has_a_caption_that_says_what_it_shows(report):
    out, _, page = report
    captions = re.findall(r"<figcaption>(.*?)</figcaption>", page)
    images = re.findall(r'<img alt="([^"]+)"', page)
    assert len(captions) == len(images) >= 7 and all(len(c) > 60 for c in captions)
    scans = plots.slug("scans/bun045-bun000")  # "/" is flattened, so the name carries a hash of its own
    assert set(images) >= {"pareto", "convergence_bunny", "aligned_bunny", f"aligned_{scans}",
                           "success_by_angle", "success_by_overlap", "stage_times"}
    assert all((out / f"{name}.png").stat().st_size > 1000 for name in images)
    assert any("good, trial" in c and "the median of 3" in c for c in captions)  # the aligned clouds' trial


def test_one_colour_per_pipeline_in_every_figure():
    assert plots.colours(["b", "a", "c"]) == plots.colours(["c", "a", "b"])  # by name, not by order met
    for count in (3, 9, 12, 18, 30):
        palette = plots.colours([f"p{i}" for i in range(count)])
        assert len(set(palette.values())) == count  # distinct
        # none grey, so none is the target's colour in the aligned-cloud pictures
        assert not any(plots._greyish(c) for c in palette.values())
    assert plots._greyish(matplotlib.colors.to_rgba(plots.TARGET_COLOUR))


def _record(pipeline: str, status: str = "ok", history: bool = False) -> RunRecord:
    if status != "ok":
        return RunRecord.failed(status, "boom", 0.2, problem="p", pipeline=pipeline, trial=0)
    row = {"iteration": 1, "elapsed_s": 0.1, "rmse": 0.1, "fitness": 1.0, "correspondences": 10,
           "rotation_error_deg": 0.5, "translation_error": 0.001, "translation_error_rel": 0.001}
    return RunRecord.from_dict({
        "problem": "p", "pipeline": pipeline, "trial": 0, "status": "ok", "success": True,
        "rotation_error_deg": 0.5, "translation_error_rel": 0.001, "iterations": 1,
        "timings": {"sample_s": 0.0, "index_build_s": 0.0, "register_s": 0.2 if history else 0.1,
                    "total_s": 0.2 if history else 0.1},
        "history": [row] if history else []})


@pytest.mark.slow  # a report with its figures
def test_missing_convergence_lines_are_explained(tmp_path):
    records = [_record("iterative", history=True), _record("adapter"), _record("slow", status="timeout")]
    missing = {}
    plots.convergence(records, "p", tmp_path, (1.0, 0.01), missing=missing)
    assert missing == {"adapter": "no per-iteration history (the registrar reports only its result)",
                       "slow": "every trial timed out"}
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r.to_dict()) + "\n" for r in records))
    build_report(tmp_path)
    page = (tmp_path / "report.html").read_text()
    assert "No line for adapter: no per-iteration history" in page and "No line for slow: every trial timed out" in page
    assert best_pipelines(summarise(records))["p"]["pipeline"] == "adapter"  # tied success, faster (0.1 s)


# --------------------------------------------------------------------------- in a real browser

def _chromium() -> str | None:
    for name in (os.environ.get("REGPIPE_CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        path = name and shutil.which(name)
        if path:
            return path
    return None


@pytest.mark.slow  # the sweep of `report`
def test_the_report_works_in_headless_chromium(report, tmp_path):
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed (pip install -r requirements-dev.txt)")
    browser_path = _chromium()
    if browser_path is None:
        pytest.skip("no Chromium on this machine: .ci/run installs Debian's chromium package "
                    "(apt-get install chromium); or set REGPIPE_CHROMIUM to a Chromium binary")
    out, rows, _ = report
    problems: list[str] = []
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=browser_path, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.on("console", lambda message: problems.append(message.text) if message.type == "error" else None)
            page.on("pageerror", lambda error: problems.append(str(error)))
            page.goto((out / "report.html").as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate("Array.from(document.images).map(i => [i.alt, i.complete && i.naturalWidth > 0])")
            assert len(images) >= 7 and all(loaded for _, loaded in images), images

            def column(table: str, index: int) -> list[str]:
                return page.evaluate(f"Array.from(document.querySelectorAll('#{table} tbody tr')).map("
                                     f"r => r.cells[{index}].dataset.sort)")

            total = 7  # "Total time [s] median, finished trials"
            assert page.evaluate("document.querySelectorAll('#summary thead th')[7].textContent") == (
                "Total time [s] median, finished trials")
            page.click("#summary thead th >> nth=7")
            up = [float(v) for v in column("summary", total)]
            page.click("#summary thead th >> nth=7")
            down = [float(v) for v in column("summary", total)]
            assert up == sorted(up) and down == sorted(up, reverse=True) and len(up) == len(rows)
            page.click("#summary thead th >> nth=1")  # by name: text order
            assert column("summary", 1) == sorted(column("summary", 1))
            page.screenshot(path=str(tmp_path / "report.png"), full_page=False)
            # nothing wider than 1280 px unless the reader scrolls a wide table's own box
            for width in (1400, 1280):
                page.set_viewport_size({"width": width, "height": 900})
                assert page.evaluate("document.body.getBoundingClientRect().width") <= 1280
                assert page.evaluate("document.documentElement.scrollWidth") <= width  # no sideways page scroll
            assert page.evaluate("Array.from(document.querySelectorAll('table')).every("
                                 "t => t.closest('.scroll') !== null)")
            # the ranking rule is stated on the first screen
            assert page.evaluate("document.getElementById('ranking').getBoundingClientRect().top") < 900
        finally:
            browser.close()
    assert problems == []
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_the_pareto_front_is_success_against_time():
    points = {"fast-poor": (0.1, 0.3), "slow-good": (2.0, 1.0), "mid": (0.5, 0.9), "dominated": (0.6, 0.8),
              "tie-a": (1.0, 0.95), "tie-b": (1.0, 0.95), "slower-same": (3.0, 1.0)}
    # a faster, more successful pipeline dominates; equal ones do not dominate each other
    assert plots.pareto_front(points) == {"fast-poor", "slow-good", "mid", "tie-a", "tie-b"}
    assert plots.pareto_front({"only": (1.0, 0.0)}) == {"only"}


