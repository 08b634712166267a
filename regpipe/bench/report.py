"""Summary, plots and a self-contained HTML page, rebuilt from results.jsonl (and the folder's config.toml, when it
still parses, for the thresholds and the pictures of aligned clouds).

The page answers "which pipeline, for what" on its first screen: each pipeline over all problems, per problem the
best pipeline and what it cost, then the success-against-time picture, all ordered by one rule
(regpipe/bench/ranking.py), stated on the page.  Below: the full table
(sortable, human column names with units, the best rows marked), every figure with a caption saying what it shows,
the environment of each run and the config.  No network: images are inline, the sorting script is a few lines.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import attrs
import numpy as np

from regpipe.bench import plots, results
from regpipe.bench.ranking import RankingRule
from regpipe.bench.config import BenchConfig, load_config
from regpipe.bench.summary import RUN_COLUMNS, judged, run_rows, summarise, time_to_success, write_csv
from regpipe.errors import InputError
from regpipe.files import write_bytes_atomically
from regpipe.metrics import SUCCESS_ROTATION_DEG, SUCCESS_TRANSLATION_REL
from regpipe.record import RunRecord
from regpipe.transform import RigidTransform

@attrs.frozen
class Figure:
    """One picture of the page and what it shows."""

    path: Path
    caption: str


#: Most problems given figures of their own (convergence, aligned clouds) and a 3-D view.
MAX_PICTURED = 12


def build_report(out: Path, skipped: list[str] | None = None) -> list[dict]:
    """Write summary.csv, the PNGs and report.html into ``out``; returns the summary rows.

    Records of earlier versions read too (regpipe/record.py): docs/paper/*/results.jsonl are such.  A line that is
    not a valid task record (edited by hand, from a broken plugin) is left out, and said as ``path:line: why``
    in ``skipped`` (where given) and on the page.
    """
    path = out / results.RESULTS
    if not path.exists():
        raise InputError(f"{out}: no {results.RESULTS} here; run `regpipe bench CONFIG --out {out}` first")
    skipped = [] if skipped is None else skipped
    records = results.read(path, skipped)
    thresholds = (SUCCESS_ROTATION_DEG, SUCCESS_TRANSLATION_REL)  # without a config that still parses
    config_text, config = "", None
    runs = results.read_runs(out / results.RUNS)  # informs only: an odd line is skipped with a note, never fatal
    if results.regular_file(out / "config.toml"):  # a FIFO there would hang the report
        # shown as it is; undecodable bytes must not cost the report (load_config below says what is wrong)
        config_text = (out / "config.toml").read_bytes().decode("utf-8", errors="replace")
        try:
            config = load_config(out / "config.toml", _config_folder(out, runs))
            thresholds = (config.success_rotation_deg, config.success_translation_rel)
        except Exception:  # a report from records alone must not depend on the config still parsing
            config = None
    rows = summarise(records)
    write_csv(rows, out / "summary.csv")
    palette = plots.colours(r.pipeline for r in records)
    rule = RankingRule.for_threshold(thresholds[0])
    best = best_pipelines(rows, rule)
    figures = _figures(records, rows, best, out, thresholds, palette, config)
    from regpipe.bench import view3d  # the 3-D view of each problem's best and worst trial

    # where runs' section starts: right after the figures; it remakes the clouds as _aligned does
    page = _page(rows, records, best, figures, config_text, thresholds, palette,
                 view3d.section(records, best, figures, config, _problem_of, problems=pictured(records)) + _runs_section(runs), rule, skipped)
    write_bytes_atomically(out / "report.html", page.encode("utf-8"))  # a failed write leaves the old page
    return rows


def _config_folder(out: Path, runs) -> Path | None:
    """Where the copied config's relative paths start: the latest run's ``config_folder`` (relative to ``out``),
    where it still is; else the copy's own folder (None)."""
    for run in reversed(runs.runs):
        folder = run.get("config_folder")
        if isinstance(folder, str) and folder:
            candidate = (out / folder).resolve()
            return candidate if candidate.is_dir() else None
    return None


def best_pipelines(rows: list[dict], rule: RankingRule | None = None) -> dict[str, dict]:
    """Per problem, its best row by ``rule`` (regpipe/bench/ranking.py; default: the 1 degree threshold's)."""
    return (rule or RankingRule()).best(rows)


# --------------------------------------------------------------------------- figures

def _figures(records: list[RunRecord], rows, best, out: Path, thresholds, palette, config) -> list[Figure]:
    figures = []
    pareto = plots.pareto(rows, out, palette)
    if pareto:
        figures.append(Figure(pareto, "Success rate (all trials) against median total time per trial, one point "
                                      "per pipeline, labelled with its median final rotation error. Upper left is "
                                      "better; the dashed line joins the pipelines that no other is both as "
                                      "successful as and faster than (the Pareto front); the others are grey."))
    by_problem: dict[str, list[RunRecord]] = {}
    for record in records:
        by_problem.setdefault(record.problem, []).append(record)
    for problem in pictured(records):
        missing: dict[str, str] = {}
        path = plots.convergence(by_problem[problem], problem, out, thresholds, palette, missing)
        notes = "".join(f" No line for {pipeline}: {reason}." for pipeline, reason in sorted(missing.items()))
        figures.append(Figure(path, f"{problem}: how the fine registrar's error falls, against registration time "
                                    f"(left) and iteration (right); median over the trials, band between the "
                                    f"quartiles; the dashed line is the success threshold.{notes}"))
        picture = _aligned(by_problem[problem], problem, best.get(problem), out, palette, config)
        if picture:
            figures.append(picture)
    for path, caption in (
        (plots.success_by_angle(records, out, colours=palette),
         "Success rate against the rotation the pipeline had to undo, all problems pooled, in six bins."),
        (plots.success_by_overlap(records, out, colours=palette),
         "Success rate against the overlap of source and target (the fraction of the source within 3 point "
         "spacings of the target under ground truth), all problems pooled."),
        (plots.stage_times(rows, out, colours=palette),
         "Where the time goes: the median time of each stage per pipeline (over its problems' medians), on a log "
         "axis so that millisecond stages such as index building show beside the registration itself."),
    ):
        if path:
            figures.append(Figure(path, caption))
    return figures


def pictured(records: list[RunRecord]) -> list[str]:
    """The problems that get figures and a 3-D view: the first :data:`MAX_PICTURED` by name (the tables and
    summary.csv hold every problem; a page of 2,000 problems' pictures would take minutes and be unreadable)."""
    return sorted({r.problem for r in records})[:MAX_PICTURED]


def _pictured_note(records: list[RunRecord]) -> str:
    problems = len({r.problem for r in records})
    if problems <= MAX_PICTURED:
        return ""
    return (f"<p>Figures per problem and the 3-D views: the first {MAX_PICTURED} of the {problems} problems by name; "
            "the tables and summary.csv hold them all.</p>")


def _aligned(records: list[RunRecord], problem: str, row: dict | None, out: Path, palette, config) -> Figure | None:
    """The best pipeline's median trial (by final rotation error) of ``problem``: its clouds before and after."""
    if row is None or config is None:
        return None
    trials = sorted((r for r in records if r.problem == problem and r.pipeline == row["pipeline"]
                     and r.status == "ok" and r.transform is not None and r.rotation_error_deg is not None),
                    key=lambda r: r.rotation_error_deg)
    if not trials:
        return None
    trial = trials[(len(trials) - 1) // 2]
    try:
        made = _problem_of(config, trial)
    except Exception:  # a dataset gone or a config changed since: the report goes on without the picture
        return None
    stages = [("start", made.initial)]
    if trial.coarse is not None:
        stages.append(("after the coarse stage", RigidTransform(np.array(trial.coarse.transform))))
    stages.append(("after registration", RigidTransform(np.array(trial.transform))))
    words = (f"{row['pipeline']}, trial {trial.trial} (the median of {len(trials)} by final error: "
             f"{trial.rotation_error_deg:.3g} deg)")
    path = plots.aligned_clouds(problem, made.source.points, made.target.points, stages, words, out,
                                palette.get(row["pipeline"]))
    return Figure(path, f"{problem}: the source (coloured) over the target (grey) for {words}, at the start, "
                        + ("after the coarse stage " if trial.coarse is not None else "")
                        + "and after registration; an orthographic view along the target's thinnest direction.")


def _problem_of(config: BenchConfig, record: RunRecord):
    from regpipe.bench.problems import make_problem

    return make_problem(config.problem_spec(record.problem), np.random.default_rng(record.problem_seed))


# --------------------------------------------------------------------------- the page

def _number(value, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def _percent_of_diagonal(value) -> str:
    return "-" if value is None else f"{100 * value:.3g}%"


def _success(row: dict) -> str:
    wins = round(row["success_rate"] * row["trials"])
    return f"{100 * row['success_rate']:.0f}% ({wins}/{row['trials']})"


def _recall(row: dict) -> str:
    if row.get("recall_rate") is None:
        return "-"
    hits = round(row["recall_rate"] * row["trials"])
    return f"{100 * row['recall_rate']:.0f}% ({hits}/{row['trials']})"


def _metres(value) -> str:
    return "-" if value is None else f"{value:.3g} m"


#: The table: header (with unit), how a row's cell reads, the value it sorts by.
COLUMNS = [
    ("Problem", lambda r: r["problem"], lambda r: r["problem"]),
    ("Pipeline", lambda r: r["pipeline"], lambda r: r["pipeline"]),
    ("Success", _success, lambda r: r["success_rate"]),
    ("Rotation error [deg] median", lambda r: _number(r["rotation_error_deg_median"]),
     lambda r: r["rotation_error_deg_median"]),
    ("Rotation error [deg] p90", lambda r: _number(r["rotation_error_deg_p90"]), lambda r: r["rotation_error_deg_p90"]),
    ("Translation error [% of diagonal] median", lambda r: _percent_of_diagonal(r["translation_error_rel_median"]),
     lambda r: r["translation_error_rel_median"]),
    ("Translation error [% of diagonal] p90", lambda r: _percent_of_diagonal(r["translation_error_rel_p90"]),
     lambda r: r["translation_error_rel_p90"]),
    ("Total time [s] median, finished trials", lambda r: _number(r["total_s_median"]), lambda r: r["total_s_median"]),
    ("Time to success [s] median", lambda r: _number(r["time_to_success_s_median"]),
     lambda r: r["time_to_success_s_median"]),
    ("Total time [s] median, successful trials", lambda r: _number(r["success_total_s_median"]),
     lambda r: r["success_total_s_median"]),
    ("Time to accuracy [s] median", lambda r: _number(r["time_to_accuracy_s_median"]),
     lambda r: r["time_to_accuracy_s_median"]),
    ("Iterations median", lambda r: _number(r["iterations_median"]), lambda r: r["iterations_median"]),
    ("Sample [s]", lambda r: _number(r["sample_s_median"]), lambda r: r["sample_s_median"]),
    ("Index build [s]", lambda r: _number(r["index_build_s_median"]), lambda r: r["index_build_s_median"]),
    ("Coarse [s]", lambda r: _number(r["coarse_s_median"]), lambda r: r["coarse_s_median"]),
    ("Coarse rotation error [deg]", lambda r: _number(r["coarse_rotation_error_deg_median"]),
     lambda r: r["coarse_rotation_error_deg_median"]),
    ("Register [s]", lambda r: _number(r["register_s_median"]), lambda r: r["register_s_median"]),
    ("Timeouts / errors", lambda r: f"{r['timeouts']} / {r['errors']}", lambda r: r["timeouts"] + r["errors"]),
]
#: Beside success where a problem's benchmark has a recall criterion: recall, and the errors in the data's units
#: (metres, as the criteria are) that it judges.
RECALL_COLUMNS = [
    ("Recall", _recall, lambda r: r.get("recall_rate")),
    ("Translation error [m] median", lambda r: _metres(r["translation_error_median"]),
     lambda r: r["translation_error_median"]),
    ("Correspondence RMSE [m] median", lambda r: _metres(r["correspondence_rmse_median"]),
     lambda r: r["correspondence_rmse_median"]),
]


def _columns(rows: list[dict]) -> list:
    """COLUMNS, with RECALL_COLUMNS after Success where any row has a recall (the RMSE where any has one)."""
    if not any(r.get("recall_rate") is not None for r in rows):
        return COLUMNS
    extra = [c for c in RECALL_COLUMNS
             if c[0] != "Correspondence RMSE [m] median" or any(r["correspondence_rmse_median"] is not None for r in rows)]
    at = next(i for i, c in enumerate(COLUMNS) if c[0] == "Success") + 1
    return COLUMNS[:at] + extra + COLUMNS[at:]


def _sort_key(value) -> str:
    if value is None:
        return ""
    return repr(float(value)) if isinstance(value, (int, float)) else str(value)


def _table(rows: list[dict], best: dict[str, dict]) -> str:
    columns = _columns(rows)
    head = "".join(f"<th>{html.escape(name)}</th>" for name, _, _ in columns)
    body = []
    for row in rows:
        marked = best.get(row["problem"]) is row
        cells = "".join(
            f'<td data-sort="{html.escape(_sort_key(key(row)))}">'
            f"{html.escape(show(row))}{' &#9733;' if marked and name == 'Pipeline' else ''}</td>"
            for name, show, key in columns)
        body.append(f'<tr class="best">{cells}</tr>' if marked else f"<tr>{cells}</tr>")
    return f'<table class="sortable" id="summary"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'


def _winners(rows: list[dict], best: dict[str, dict], palette, rule: RankingRule) -> str:
    recall = any(r.get("recall_rate") is not None for r in rows)
    lines = []
    for problem, row in sorted(best.items()):
        others = rule.order(r for r in rows if r["problem"] == problem and r is not row)
        runner = (f"{html.escape(others[0]['pipeline'])}: {_success(others[0])}, "
                  f"{_number(others[0]['time_to_success_s_median'])} s" if others else "-")
        lines.append(
            f"<tr><td>{html.escape(problem)}</td><td>{_swatch(palette, row['pipeline'])}"
            f"<b>{html.escape(row['pipeline'])}</b></td><td>{_success(row)}</td>"
            + (f"<td>{_recall(row)}</td>" if recall else "")
            + f"<td>{_number(row['rotation_error_deg_median'])}</td>"
            f"<td>{_percent_of_diagonal(row['translation_error_rel_median'])}</td>"
            f"<td>{_number(row['time_to_success_s_median'])}</td><td>{_number(row['success_total_s_median'])}</td>"
            f"<td>{runner}</td></tr>")
    head = ("<tr><th>Problem</th><th>Best pipeline</th><th>Success</th>" + ("<th>Recall</th>" if recall else "")
            + "<th>Rotation error [deg] median</th>"
            "<th>Translation error [% of diagonal] median</th><th>Time to success [s] median</th>"
            "<th>Total time [s] median, the same trials</th><th>Runner-up (success, time to success)</th></tr>")
    return f'<table class="sortable" id="winners"><thead>{head}</thead><tbody>{"".join(lines)}</tbody></table>'


def _overall(records: list[RunRecord], best: dict[str, dict], palette, rule: RankingRule) -> str:
    """One row per pipeline over all its trials: success (and recall, over the trials of the problems whose benchmark
    has a criterion, where any has), median error and times (time to success and total time over the same, successful
    trials), and the problems it won; ordered by ``rule``, as the per-problem bests are."""
    lines = []
    criterion = judged(records)
    by_pipeline: dict[str, list[RunRecord]] = {}
    for record in records:
        by_pipeline.setdefault(record.pipeline, []).append(record)
    won = [row["pipeline"] for row in best.values()]

    def median(values) -> float | None:
        values = [v for v in values if v is not None]
        return float(np.median(values)) if values else None

    pooled = []
    for pipeline, trials in by_pipeline.items():
        ok = [t for t in trials if t.status == "ok"]
        succeeded = [t for t in ok if t.success]
        pooled.append({
            "pipeline": pipeline, "trials": len(trials), "wins": len(succeeded),
            "success_rate": len(succeeded) / len(trials),
            "rotation_error_deg_median": median(t.rotation_error_deg for t in ok),
            "time_to_success_s_median": median(time_to_success(t) for t in succeeded),
            "success_total_s_median": median(t.timings.total_s for t in succeeded if t.timings),
            "total_s_median": median(t.timings.total_s for t in ok if t.timings),
            "benchmarked": [t for t in trials if t.problem in criterion]})
    for row in rule.order(pooled):
        recall = ""
        if criterion:
            benchmarked = row["benchmarked"]
            hits = sum(t.recall is True for t in benchmarked)
            recall = (f"<td>{100 * hits / len(benchmarked):.1f}% ({hits}/{len(benchmarked)})</td>" if benchmarked
                      else "<td>-</td>")
        pipeline, wins, count = row["pipeline"], row["wins"], row["trials"]
        lines.append(
            f"<tr><td>{_swatch(palette, pipeline)}<b>{html.escape(pipeline)}</b></td>"
            f"<td>{100 * wins / count:.1f}% ({wins}/{count})</td>{recall}"
            f"<td>{_number(row['rotation_error_deg_median'])}</td>"
            f"<td>{_number(row['time_to_success_s_median'])}</td><td>{_number(row['success_total_s_median'])}</td>"
            f"<td>{_number(row['total_s_median'])}</td><td>{won.count(pipeline)} of {len(best)}</td></tr>")
    head = ("<tr><th>Pipeline</th><th>Success, all trials</th>"
            + ("<th>Recall, benchmark trials</th>" if criterion else "") + "<th>Rotation error [deg] median</th>"
            "<th>Time to success [s] median</th><th>Total time [s] median, the same trials</th>"
            "<th>Total time [s] median, all finished trials</th><th>Problems won</th></tr>")
    return f'<table class="sortable" id="overall"><thead>{head}</thead><tbody>{"".join(lines)}</tbody></table>'


def _swatch(palette, pipeline: str) -> str:
    colour = palette.get(pipeline)
    if colour is None:
        return ""
    hex_colour = "#" + "".join(f"{round(255 * c):02x}" for c in colour[:3])
    return f'<span class="swatch" style="background:{hex_colour}"></span>'


def _runs_section(runs: results.Runs) -> str:
    """Where and how each `regpipe bench` invocation ran: one row per line of runs.jsonl."""
    if not runs.runs and not runs.skipped:
        return ""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in RUN_COLUMNS)
    body = "".join(
        "<tr>" + "".join(f"<td>{'<br>'.join(html.escape(line) for line in row[c])}</td>" for c in RUN_COLUMNS) + "</tr>"
        for row in run_rows(runs.runs)
    )
    notes = "".join(f"<li>{html.escape(note)}, skipped</li>" for note in runs.skipped)
    notes = f"<p>Lines of {results.RUNS} that are not runs:</p><ul>{notes}</ul>" if notes else ""
    return (f'<h2 id="runs">Environment of each run</h2><div class="scroll"><table class="runs"><tr>{head}</tr>{body}'
            f'</table></div>{notes}')


def _figure(figure: Figure) -> str:
    data = base64.b64encode(figure.path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(figure.path.stem)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(figure.caption)}</figcaption></figure>")


def _skipped_note(skipped: list[str], shown: int = 10) -> str:
    """The lines of results.jsonl left out of the report, and why (the first few)."""
    if not skipped:
        return ""
    items = "".join(f"<li><code>{html.escape(line)}</code></li>" for line in skipped[:shown])
    more = f"<li>and {len(skipped) - shown} more</li>" if len(skipped) > shown else ""
    return (f'<p id="skipped"><b>{len(skipped)} line{"s" if len(skipped) > 1 else ""} of {results.RESULTS} left '
            f"out:</b> not valid task records.</p><ul>{items}{more}</ul>")


def _recall_note(records: list[RunRecord]) -> str:
    """What recall is, where the page shows it (a problem whose benchmark has a criterion); nothing otherwise."""
    problems = sorted(judged(records))
    if not problems:
        return ""
    rmse = any(r.correspondence_rmse is not None for r in records)
    return (f"\n<p>Recall (registration recall; {html.escape(', '.join(problems))}): the fraction of trials that met "
            "their benchmark's own criterion (its published rotation and translation thresholds in the data's units, "
            "and for 3DMatch the ground-truth correspondences' RMSE where the scene has gt.info; docs/benchmarks.md "
            "lists them) rather than the success thresholds above; timeouts and errors count as misses."
            + (" Correspondence RMSE: that RMSE, from the information matrix (Choi et al. 2015)." if rmse else "")
            + "</p>")


# Click a header to sort by it (again: the other way); numbers compare as numbers, a blank cell sorts last.
_SORT_SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  table.querySelectorAll("thead th").forEach(function (th, column) {
    th.addEventListener("click", function () {
      var body = table.tBodies[0], rows = Array.from(body.rows);
      var up = th.dataset.order !== "up";
      table.querySelectorAll("thead th").forEach(function (other) { delete other.dataset.order; });
      th.dataset.order = up ? "up" : "down";
      function key(row) {
        var cell = row.cells[column], text = cell.dataset.sort !== undefined ? cell.dataset.sort : cell.textContent;
        var number = parseFloat(text);
        return text === "" ? null : (isNaN(number) || !/^[-+0-9.einf]+$/i.test(text) ? text : number);
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === null || y === null) { return x === y ? 0 : (x === null ? 1 : -1); }
        var order = (typeof x === typeof y) ? (x < y ? -1 : x > y ? 1 : 0) : String(x).localeCompare(String(y));
        return up ? order : -order;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""


def _page(rows: list[dict], records: list[RunRecord], best: dict[str, dict], figures: list[Figure],
          config_text: str, thresholds, palette, runs: str = "", rule: RankingRule | None = None,
          skipped: list[str] = ()) -> str:
    rule = rule or RankingRule.for_threshold(thresholds[0])
    count = len(records)
    problems = len({r["problem"] for r in rows})
    pipelines = len({r["pipeline"] for r in rows})
    first, rest = (figures[:1], figures[1:]) if figures and figures[0].path.stem == "pareto" else ([], figures)
    config = f'<h2 id="config">Configuration</h2><pre>{html.escape(config_text)}</pre>' if config_text else ""
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>regpipe bench report</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em auto; padding: 0 1em; color: #222; max-width: 1200px; }}
.scroll {{ max-width: 100%; overflow-x: auto; }} pre {{ overflow-x: auto; }}
table {{ border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0 1.5em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; }}
td {{ white-space: nowrap; }} table.runs td {{ white-space: normal; }}
th {{ background: #f0f0f0; }} td:nth-child(-n+2) {{ text-align: left; }}
table.sortable th {{ cursor: pointer; }} th[data-order=up]::after {{ content: " \\25B2"; }}
th[data-order=down]::after {{ content: " \\25BC"; }}
tr.best td {{ background: #eef7ee; }}
.swatch {{ display: inline-block; width: 0.8em; height: 0.8em; margin-right: 0.4em; border-radius: 2px; }}
table.runs td {{ text-align: left; vertical-align: top; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }} figcaption {{ color: #444; max-width: 60em; }}
pre {{ background: #f7f7f7; padding: 1em; }}
</style></head><body>
<h1>regpipe bench report</h1>
<p>{count} tasks: {problems} problems x {pipelines} pipelines. A trial succeeds when its final rotation error is under
{thresholds[0]:g} deg and its translation error under {100 * thresholds[1]:g}% of the target's diagonal (errors of
the final estimate against ground truth).</p>
<p id="ranking"><b>Ranking, in every table, "best" and "won" here:</b> {html.escape(rule.describe())} Time to
success: the time until the estimate first met both thresholds, end to end (sampling, index, coarse stage and the
fine registrar's iterations up to that point; a registrar that reports no per-iteration history counts its whole
time); the total time beside it is over the same successful trials.</p>{_skipped_note(skipped)}{_recall_note(records)}
<h2 id="pipelines">Pipelines over all problems</h2>
<div class="scroll">{_overall(records, best, palette, rule)}</div>
<h2 id="best">Best pipeline per problem</h2>
<div class="scroll">{_winners(rows, best, palette, rule)}</div>
{"".join(_figure(f) for f in first)}
<h2 id="summary-table">All pipelines</h2>
<p>Medians and 90th percentiles over the finished trials; &#9733; marks each problem's best. Time to accuracy: the
registration time at which an iteration first met both thresholds (registrars that report per-iteration history).
Click a column to sort.</p>
<div class="scroll">{_table(rows, best)}</div>
<h2 id="figures">Figures</h2>{_pictured_note(records)}{"".join(_figure(f) for f in rest)}
{runs}
{config}
<script>{_SORT_SCRIPT}</script>
</body></html>
"""
