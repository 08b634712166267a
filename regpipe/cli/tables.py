"""What the commands print through rich, in one place: the console, tables that fit it, and marked lines.

rich is imported when something is printed, not before (``--json`` output needs none of it).

A table fits the console's width: its cells wrap at spaces, never inside a word, and where even that is too wide
the columns of the highest ``priority`` number go first (0: always kept), said under the table.  ``wide``
(``--wide``) shows every column at full width, however wide the table.  Nothing is cut short with an ellipsis.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import attrs

#: The width of output that is not a terminal (a pipe, a file): ``COLUMNS`` when set, else this.
PIPE_WIDTH = 160


@attrs.frozen
class Column:
    """A column: its header and its priority (0: always shown; where the table is too wide for the console, the
    columns of the highest number go first, the rightmost of equals first)."""

    header: str
    priority: int = 0


def console():
    from rich.console import Console

    out = Console()
    if not out.is_terminal:  # pipes and files: wide enough not to fold dataset names, unless COLUMNS says
        columns = os.environ.get("COLUMNS", "")
        out = Console(width=int(columns) if columns.isdigit() and int(columns) > 0 else PIPE_WIDTH)
    return out


def table(title: str, columns: Sequence[str | Column], rows: Sequence[Sequence[Any]], *, width: int | None = None,
          wide: bool = False):
    """A table of plain text (``None`` shows as nothing; brackets are not markup), fitted to ``width`` (default:
    the console's) or, ``wide``, every column at its full width."""
    from rich.markup import escape
    from rich.table import Table

    columns = [c if isinstance(c, Column) else Column(c) for c in columns]
    cells = [["" if v is None else str(v) for v in row] for row in rows]
    if width is None and not wide:
        width = console().width
    kept, widths = layout(columns, cells, None if wide else width)
    dropped = [columns[i].header for i in range(len(columns)) if i not in kept]
    caption = None
    if dropped:
        caption = (f"not shown at {width} columns: {', '.join(dropped)} (--wide shows every column)")
    shown = Table(title=title, caption=escape(caption) if caption else None)
    for i, w in zip(kept, widths):
        shown.add_column(escape(columns[i].header), width=w, overflow="fold")  # fold: never an ellipsis
    for row in cells:
        shown.add_row(*(escape(row[i]) for i in kept))
    return shown


def show(out, title: str, columns: Sequence[str | Column], rows: Sequence[Sequence[Any]], *, wide: bool = False) -> None:
    """Print :func:`table` on the console ``out``: fitted to its width, or every column at full width (the console
    widened for it)."""
    _print(out, table(title, columns, rows, width=out.width, wide=wide), wide)


def _print(out, shown, wide: bool) -> None:
    if wide:  # the console as wide as the table, so that rich folds nothing
        out.width = max(out.width, table_width([c.width for c in shown.columns]))
    out.print(shown)


def table_width(widths: Sequence[int]) -> int:
    """The width of a table whose columns hold ``widths`` characters of text: rich's default box, one space of
    padding on each side of a cell, a rule between columns and at both edges."""
    return sum(widths) + 3 * len(widths) + 1


def layout(columns: Sequence[Column], cells: Sequence[Sequence[str]], width: int | None) -> tuple[list[int], list[int]]:
    """The columns kept (indices) and the text width of each, for a table at most ``width`` wide (None: no limit,
    every column at full width).

    Cells wrap at spaces only, so a column needs at least its longest word; it is comfortable when no data
    cell wraps (only its header may).  Columns go, the highest priority number first, until the rest fit
    comfortably; where even the columns of priority 0 do not, until the rest fit with cells wrapped.  Then each
    column gets up to its longest line, the smallest needs first.  When the columns of priority 0 do not fit
    even wrapped, rich folds their longest words (still no ellipsis).
    """
    from rich.cells import cell_len

    def longest(texts, split) -> int:
        return max((cell_len(piece) for text in texts for piece in split(text)), default=1) or 1

    words, lines = str.split, str.splitlines
    data = [[row[i] for row in cells] for i in range(len(columns))]
    least = [max(longest([c.header], words), longest(d, words)) for c, d in zip(columns, data)]
    comfortable = [max(longest([c.header], words), longest(d, lines)) for c, d in zip(columns, data)]
    full = [max(longest([c.header], lines), longest(d, lines)) for c, d in zip(columns, data)]
    if width is None:
        return list(range(len(columns))), full

    def fitting(need: list[int]) -> list[int]:
        kept = list(range(len(columns)))
        droppable = sorted((i for i in kept if columns[i].priority > 0), key=lambda i: (columns[i].priority, i))
        while droppable and table_width([need[i] for i in kept]) > width:
            kept.remove(droppable.pop())
        return kept

    kept, need = fitting(comfortable), comfortable
    if table_width([need[i] for i in kept]) > width:
        kept, need = fitting(least), least
    if table_width([need[i] for i in kept]) > width:  # priority 0 alone overflows: its longest words are folded
        return kept, _fill({i: 0 for i in kept}, {i: least[i] for i in kept}, width - table_width([0] * len(kept)))
    widths = {i: need[i] for i in kept}
    return kept, _fill(widths, {i: full[i] for i in kept}, width - table_width(list(widths.values())))


def _fill(widths: dict[int, int], wants: dict[int, int], spare: int) -> list[int]:
    """``widths`` grown by ``spare`` characters in all, each toward what it ``wants``, the smallest wants first and
    none beyond its fair share of what is left (water-filling)."""
    widths = dict(widths)
    wanting = sorted((i for i in widths if wants[i] > widths[i]), key=lambda i: wants[i] - widths[i])
    while spare > 0 and wanting:
        share = max(1, spare // len(wanting))
        i = wanting.pop(0)
        more = min(wants[i] - widths[i], share, spare)
        widths[i] += more
        spare -= more
    return [max(1, w) for w in widths.values()]


# regpipe bench and regpipe report: a sweep's summary rows (regpipe.bench.summary.summarise) -----------------

def _fmt(value, digits=3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _stages(r: dict) -> str:
    coarse = "" if r.get("coarse_s_median") is None else f"{_fmt(r['coarse_s_median'], 2)}+"
    return (f"{_fmt(r['sample_s_median'], 2)} / {_fmt(r['index_build_s_median'], 2)} / "
            f"{coarse}{_fmt(r['register_s_median'], 2)}")


#: The summary table's columns: header, priority (the first to go at a narrow width: the highest), cell of a row.
BENCH_COLUMNS: list[tuple[Column, Callable[[dict], str]]] = [
    (Column("problem"), lambda r: r["problem"]),
    (Column("pipeline"), lambda r: r["pipeline"]),
    (Column("success"), lambda r: f"{r['success_rate']:.0%} of {r['trials']}"),
    (Column("recall", 1), lambda r: "-" if r.get("recall_rate") is None else f"{r['recall_rate']:.0%} of {r['trials']}"),
    (Column("rot err deg"), lambda r: _fmt(r["rotation_error_deg_median"], 2)),
    (Column("trans err rel", 3), lambda r: _fmt(r["translation_error_rel_median"], 2)),
    (Column("iters", 5), lambda r: _fmt(r["iterations_median"])),
    (Column("to acc. s", 4), lambda r: _fmt(r["time_to_accuracy_s_median"], 2)),
    (Column("total s", 2), lambda r: _fmt(r["total_s_median"], 2)),
    (Column("sample / index / register s", 6), _stages),
    (Column("timeout / error", 2), lambda r: f"{r['timeouts']} / {r['errors']}"),
]


def bench_table(rows: list[dict], *, width: int | None = None, wide: bool = False):
    """The terminal table of a sweep: medians (p90 in summary.csv), stage times as sample / index / register
    (coarse+register), fitted to ``width`` (the console's by default) or every column (``wide``)."""
    recall = any(r.get("recall_rate") is not None for r in rows)  # a column only where a benchmark criterion judged
    chosen = [(c, cell) for c, cell in BENCH_COLUMNS if recall or c.header != "recall"]
    return table("regpipe bench: medians over trials", [c for c, _ in chosen],
                 [[cell(r) for _, cell in chosen] for r in rows], width=width, wide=wide)


def show_bench(out, rows: list[dict], *, wide: bool = False) -> None:
    """Print :func:`bench_table` on the console ``out`` (widened for it when ``wide``)."""
    _print(out, bench_table(rows, width=out.width, wide=wide), wide)


def print_line(text: str, mark: str | None = None) -> None:
    """One line of plain ``text`` (brackets are not markup), after ``mark:`` (rich markup) when given; not broken
    at the terminal's width (the terminal wraps it; a command in it stays one piece to copy, and to grep)."""
    from rich.markup import escape

    console().print(escape(text) if mark is None else f"{mark}: " + escape(text), highlight=False, soft_wrap=True)
