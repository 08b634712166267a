"""What the commands print through rich, in one place: the console, tables, and marked lines.

rich is imported when something is printed, not before (``--json`` output needs none of it).
"""

from __future__ import annotations

from typing import Any


def console():
    from rich.console import Console

    out = Console()
    if not out.is_terminal:  # pipes and files: wide enough not to fold dataset names
        out = Console(width=160)
    return out


def table(title: str, columns: list[str], rows: list[list[Any]]):
    """A table of plain text (``None`` shows as nothing; brackets are not markup)."""
    from rich.markup import escape
    from rich.table import Table

    shown = Table(title=title)
    for i, column in enumerate(columns):
        shown.add_column(column, no_wrap=(i == 0))
    for row in rows:
        shown.add_row(*(escape("" if v is None else str(v)) for v in row))
    return shown


def print_line(text: str, mark: str | None = None) -> None:
    """One line of plain ``text`` (brackets are not markup), after ``mark:`` (rich markup) when given; not broken
    at the terminal's width (the terminal wraps it; a command in it stays one piece to copy, and to grep)."""
    from rich.markup import escape

    console().print(escape(text) if mark is None else f"{mark}: " + escape(text), highlight=False, soft_wrap=True)
