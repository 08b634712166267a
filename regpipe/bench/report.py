"""Summary, plots and a self-contained HTML page, rebuilt from results.jsonl alone."""

from __future__ import annotations

import base64
import html
from pathlib import Path

from regpipe.bench import plots, results
from regpipe.bench.config import load_config
from regpipe.bench.summary import COLUMNS, RUN_COLUMNS, run_rows, summarise, write_csv
from regpipe.errors import InputError
from regpipe.files import write_bytes_atomically

DEFAULT_THRESHOLDS = (1.0, 0.01)


def build_report(out: Path) -> list[dict]:
    """Write summary.csv, the PNGs and report.html into ``out``; returns the summary rows.

    Records of earlier versions read too (regpipe/record.py): docs/paper/*/results.jsonl are such.
    """
    path = out / results.RESULTS
    if not path.exists():
        raise InputError(f"{out}: no {results.RESULTS} here; run `regpipe bench CONFIG --out {out}` first")
    records = results.read(path)
    thresholds = DEFAULT_THRESHOLDS
    config_text = ""
    if results.regular_file(out / "config.toml"):  # a FIFO there would hang the report
        # shown as it is; undecodable bytes must not cost the report (load_config below says what is wrong)
        config_text = (out / "config.toml").read_bytes().decode("utf-8", errors="replace")
        try:
            config = load_config(out / "config.toml")
            thresholds = (config.success_rotation_deg, config.success_translation_rel)
        except Exception:  # a report from records alone must not depend on the config still parsing
            pass
    rows = summarise(records)
    write_csv(rows, out / "summary.csv")
    images = [plots.convergence(records, problem, out, thresholds) for problem in sorted({r.problem for r in records})]
    images += [p for p in (plots.success_by_angle(records, out), plots.success_by_overlap(records, out),
                                   plots.stage_times(rows, out)) if p is not None]
    runs = results.read_runs(out / results.RUNS)  # informs only: an odd line is skipped with a note, never fatal
    page = _page(rows, images, config_text, len(records), _runs_section(runs))
    write_bytes_atomically(out / "report.html", page.encode("utf-8"))  # a failed write leaves the old page
    return rows


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return html.escape(str(value))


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
    return f'<h2>Runs</h2><table class="runs"><tr>{head}</tr>{body}</table>{notes}'


def _page(rows: list[dict], images: list[Path], config_text: str, count: int, runs: str = "") -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in COLUMNS)
    body = "".join("<tr>" + "".join(f"<td>{_cell(r[c])}</td>" for c in COLUMNS) + "</tr>" for r in rows)
    figures = "".join(
        f'<figure><img alt="{html.escape(p.stem)}" src="data:image/png;base64,'
        f'{base64.b64encode(p.read_bytes()).decode("ascii")}"><figcaption>{html.escape(p.stem)}</figcaption></figure>'
        for p in images
    )
    config = f"<h2>Configuration</h2><pre>{html.escape(config_text)}</pre>" if config_text else ""
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>regpipe bench report</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.85em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; }}
th {{ background: #f0f0f0; }} td:nth-child(-n+2) {{ text-align: left; }}
table.runs td {{ text-align: left; vertical-align: top; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }} pre {{ background: #f7f7f7; padding: 1em; }}
</style></head><body>
<h1>regpipe bench report</h1>
<p>{count} finished tasks. Medians over trials unless marked p90; errors of the final transform against ground truth;
time to accuracy is the registration time at which an iteration first met the success thresholds.</p>
<h2>Summary</h2><table><tr>{head}</tr>{body}</table>
<h2>Figures</h2>{figures}
{runs}
{config}
</body></html>
"""
