"""The report's 3-D view (regpipe/bench/view3d.py): which trials it shows, what it sends (few points, the same ones
each time, finite JSON, the still picture named as fallback) and that it works in a real browser (headless Chromium:
the canvas drawn, a drag turns it, no console errors, nothing fetched)."""

import json
import math
import re

import numpy as np
import pytest
from test_report import _chromium, _toml  # the browser the other browser test finds, and its sweep-as-TOML

from regpipe.bench import plots, run_bench, view3d
from regpipe.bench.config import parse_config
from regpipe.bench.executors import LocalExecutor
from regpipe.bench.report import Figure, _problem_of, build_report
from regpipe.record import RunRecord
from regpipe.transform import RigidTransform


def _record(pipeline: str, trial: int, error: float | None = None, status: str = "ok", problem: str = "p",
            coarse: bool = False) -> RunRecord:
    if status != "ok":
        return RunRecord.failed(status, "boom", 0.2, problem=problem, pipeline=pipeline, trial=trial)
    turn = RigidTransform.from_rotvec([0.0, 0.0, error or 0.0], degrees=True)
    data = {"problem": problem, "pipeline": pipeline, "trial": trial, "problem_seed": 100 + trial, "status": "ok",
            "success": error < 1, "rotation_error_deg": error, "translation_error_rel": 0.001, "iterations": 3,
            "transform": turn.matrix.tolist(),
            "timings": {"sample_s": 0.0, "index_build_s": 0.0, "register_s": 0.1, "total_s": 0.1}, "history": []}
    if coarse:
        data["coarse"] = {"transform": np.eye(4).tolist(), "rotation_error_deg": 2.0}
    return RunRecord.from_dict(data)


# --------------------------------------------------------------------------- which trials

def test_best_is_the_best_pipelines_lowest_error_and_worst_the_problems_highest():
    records = [_record("good", 0, 0.30), _record("good", 1, 0.05), _record("good", 2, 0.20),
               _record("poor", 0, 9.0), _record("poor", 1, 40.0), _record("poor", 2, status="timeout"),
               _record("lone", 0, 0.01, problem="q")]
    best = {"p": {"pipeline": "good"}, "q": {"pipeline": "lone"}}
    chosen = view3d.choose(records, best)
    assert [(role, r.pipeline, r.trial) for role, r in chosen["p"]] == [("best", "good", 1), ("worst", "poor", 1)]
    # the best pipeline need not hold the lowest error of the problem: best is its own lowest
    best = {"p": {"pipeline": "poor"}, "q": {"pipeline": "lone"}}
    chosen = view3d.choose(records, best)
    assert [(role, r.pipeline, r.trial) for role, r in chosen["p"]] == [("best", "poor", 0), ("worst", "poor", 1)]
    assert [(role, r.trial) for role, r in chosen["q"]] == [("best and worst", 0)]  # one trial: shown once


def test_a_problem_without_finished_trials_has_no_view_and_one_without_its_best_shows_the_worst():
    records = [_record("good", 0, status="timeout"), _record("poor", 0, 12.0),
               _record("good", 0, status="error", problem="q")]
    chosen = view3d.choose(records, {"p": {"pipeline": "good"}, "q": {"pipeline": "good"}})
    assert list(chosen) == ["p"] and [(role, r.pipeline) for role, r in chosen["p"]] == [("worst", "poor")]


# --------------------------------------------------------------------------- the clouds

def test_subsampling_keeps_a_few_thousand_finite_points_the_same_each_time():
    points = np.random.default_rng(5).normal(size=(50_000, 3))
    points[7] = np.nan
    picked = view3d.subsample(points)
    assert picked.shape == (view3d.POINTS, 3) and np.isfinite(picked).all()
    assert np.array_equal(picked, view3d.subsample(points))  # a fixed seed
    assert len(np.unique(picked, axis=0)) == view3d.POINTS  # no point twice
    assert view3d.subsample(points[:100]).shape == (99, 3)  # fewer than asked: all the finite ones


def test_a_scene_is_centred_on_the_target_and_its_matrices_move_the_source_as_the_transform_does():
    rng = np.random.default_rng(1)
    target = rng.normal(size=(5000, 3)) * [3.0, 1.0, 0.2] + [10.0, -4.0, 2.0]
    truth = RigidTransform.from_rotvec([0.2, -0.1, 0.3], translation=[0.5, 0.0, 1.0])
    source = truth.inverse().apply(target)
    clouds, matrix = view3d.scene(source, target, count=1000)
    shown_target = np.array(clouds["target"]).reshape(-1, 3)
    shown_source = np.array(clouds["source"]).reshape(-1, 3)
    assert len(shown_target) == len(shown_source) == 1000
    assert np.abs(shown_target.mean(axis=0)).max() < 1e-3 and np.abs(shown_target).max() < 1  # in diagonals
    spread = shown_target.std(axis=0)
    assert spread[0] > spread[1] > spread[2]  # on the target's principal axes: the first view is along the thinnest
    m = np.array(matrix(truth)).reshape(4, 4).T  # column-major
    moved = shown_source @ m[:3, :3].T + m[:3, 3]
    # the same subset of both clouds (same count, same seed): the true pose puts each source point on its target one
    assert np.abs(moved - shown_target).max() < 1e-3


def test_the_json_is_compact_and_finite_and_every_layer_has_its_matrix():
    rng = np.random.default_rng(2)
    target = rng.normal(size=(3000, 3))
    clouds, matrix = view3d.scene(target + 0.1, target)
    text = view3d._json({"scenes": [clouds], "views": [{"stages": {"start": matrix(RigidTransform.identity())}}]})
    data = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in the JSON"))
    values = data["scenes"][0]["target"] + data["scenes"][0]["source"] + data["views"][0]["stages"]["start"]
    assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)
    assert max(len(repr(v)) for v in data["scenes"][0]["target"]) <= 7  # "-0.1234": 4 decimals of the diagonal
    assert len(text) < 25 * 2 * view3d.POINTS  # bytes per point, both clouds
    assert "<" not in view3d._json({"problem": "</script><b>"})
    with pytest.raises(ValueError):
        view3d._json([float("nan")])


def test_the_fragment_names_its_still_picture_and_holds_one_library(tmp_path):
    config = parse_config({
        "bench": {"trials": 2},
        "problems": [{"name": "bunny", "dataset": "stanford-bunny", "base_sampler": "random(n=3000)"}],
        "pipelines": {"good": {"registrar": "icp"}, "poor": {"registrar": "icp"}}})
    records = [_record("good", 0, 0.1, problem="bunny", coarse=True), _record("poor", 1, 30.0, problem="bunny")]
    figures = [Figure(tmp_path / "aligned_bunny.png", "the still")]
    fragment = view3d.section(records, {"bunny": {"pipeline": "good"}}, figures, config, _problem_of)
    assert fragment.startswith('<h2 id="view3d">3-D view</h2>')
    assert fragment.count("<canvas") == 1 and 'data-still="aligned_bunny"' in fragment and "<noscript>" in fragment
    assert fragment.count("regl 2.1.1") == 1 and "Permission is hereby granted" in fragment  # the licence with it
    assert fragment.count("<script") == 3 and fragment.lower().count("</script") == 3  # data, library, glue
    data = json.loads(re.search(r'<script type="application/json" class="view3d-data">(.*?)</script>',
                                fragment).group(1))
    assert [v["label"].split(":")[0] for v in data["views"]] == ["best", "worst"]
    assert list(data["views"][0]["stages"]) == ["start", "coarse", "final"]  # the coarse layer where there is one
    assert list(data["views"][1]["stages"]) == ["start", "final"]
    assert len(data["scenes"]) == 2  # trials 0 and 1: two problems, two pairs of clouds
    assert all(len(s["target"]) == 3 * view3d.POINTS for s in data["scenes"])
    # no still picture among the figures: none named; no config: no section
    best = {"bunny": {"pipeline": "good"}}
    assert 'data-still=""' in view3d.section(records, best, [], config, _problem_of)
    assert view3d.section(records, best, figures, None, _problem_of) == ""

    def gone(config, record):
        raise FileNotFoundError("the dataset is gone")

    assert view3d.section(records, best, figures, config, gone) == ""  # as the still picture: the page goes on


# --------------------------------------------------------------------------- in a real browser

SWEEP = {
    "bench": {"trials": 1, "seed": 4},
    "problems": [
        {"name": "bunny", "dataset": "stanford-bunny", "base_sampler": "random(n=3000)", "rotation_deg": [5, 10]},
        {"name": "scans", "type": "scan-pairs", "pairs": [["bun045", "bun000"]]},
    ],
    "pipelines": {
        "good": {"sampler": "random(n=1500)", "registrar": "icp-plane"},
        "poor": {"sampler": "random(n=1500)", "registrar": "icp(max_iterations=2)"},
    },
}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("view3d")
    run_bench(parse_config(SWEEP), out, LocalExecutor(workers=1, time_limit_s=120), progress=False)
    (out / "config.toml").write_text(_toml(SWEEP))
    build_report(out)
    return out


@pytest.mark.slow  # a sweep
def test_the_report_has_a_3d_view_per_problem(sweep):
    page = (sweep / "report.html").read_text()
    assert page.count('<h2 id="view3d">') == 1 and page.count('class="view3d"') == 2
    assert page.count("regl 2.1.1") == 1  # the library once per page, not per problem
    assert page.index('id="figures"') < page.index('id="view3d"')
    for name in ("aligned_bunny", f"aligned_{plots.slug('scans/bun045-bun000')}"):
        assert f'data-still="{name}"' in page and f'<img alt="{name}"' in page  # the fallback is in the page


def _pixels(element) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(element.screenshot())).convert("RGB")).astype(int)


@pytest.mark.slow  # the sweep of `sweep`
def test_the_3d_view_draws_turns_and_falls_back_in_headless_chromium(sweep):
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed (pip install -r requirements-dev.txt)")
    browser_path = _chromium()
    if browser_path is None:
        pytest.skip("no Chromium on this machine: .ci/run installs Debian's chromium package "
                    "(apt-get install chromium); or set REGPIPE_CHROMIUM to a Chromium binary")
    url = (sweep / "report.html").as_uri()
    problems: list[str] = []
    requests: list[str] = []
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=browser_path, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.on("console", lambda message: problems.append(message.text) if message.type == "error" else None)
            page.on("pageerror", lambda error: problems.append(str(error)))
            page.on("request", lambda request: requests.append(request.url))
            page.goto(url)
            page.wait_for_load_state("load")
            canvases = page.locator(".view3d canvas")
            assert canvases.count() == 2
            for i in range(2):
                canvas = canvases.nth(i)
                canvas.scroll_into_view_if_needed()
                assert canvas.get_attribute("data-draws") == "1"  # drawn once, on load
                before = _pixels(canvas)
                colours = len(np.unique(before.reshape(-1, 3), axis=0))
                assert colours > 3 and (before != 255).any(axis=2).mean() > 0.005, colours  # not blank
                box = canvas.bounding_box()
                x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
                page.mouse.move(x, y)
                page.mouse.down()
                page.mouse.move(x + 120, y + 40, steps=6)
                page.mouse.up()
                assert int(canvas.get_attribute("data-draws")) > 1
                after = _pixels(canvas)
                assert (np.abs(after - before).sum(axis=2) > 30).mean() > 0.002  # the drag turned the clouds
                page.mouse.wheel(0, -400)  # zoom in: redraws, the page does not scroll under it
            # the worst trial, the layers switched off one by one: still drawing, still no errors
            page.locator(".view3d input[type=radio] >> nth=1").check()
            page.locator(".view3d-legend input >> nth=0").uncheck()
            assert page.evaluate("document.querySelector('.view3d canvas').dataset.draws") != "1"
            page.close()

            # without WebGL: the still picture in the canvas's place, loaded
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.on("console", lambda message: problems.append(message.text) if message.type == "error" else None)
            page.on("pageerror", lambda error: problems.append(str(error)))
            page.on("request", lambda request: requests.append(request.url))
            page.add_init_script("HTMLCanvasElement.prototype.getContext = function () { return null; };")
            page.goto(url)
            page.wait_for_load_state("load")
            shown = page.evaluate("""Array.from(document.querySelectorAll('.view3d')).map(b => [
                b.querySelector('canvas').hidden, !b.querySelector('.view3d-fallback').hidden,
                Array.from(b.querySelectorAll('img')).map(i => i.complete && i.naturalWidth > 0)])""")
            assert shown == [[True, True, [True]], [True, True, [True]]], shown
        finally:
            browser.close()
    assert problems == []
    assert requests == [url, url], requests  # the page itself, once per visit: no library, no font, no image fetched
