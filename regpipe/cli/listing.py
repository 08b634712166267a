"""``regpipe plugins`` (every component and who provides it) and ``regpipe datasets`` (list, or fetch one)."""

from __future__ import annotations

import json
from typing import Any

from regpipe import datasets
from regpipe.cli import tables
from regpipe.registry import canonical_name, default_registry
from regpipe.cli.guards import json_output


def cmd_plugins(args) -> int:
    registry = default_registry()
    registry.check_all()
    shared = {(kind, name) for kind in ("sampler", "index", "registrar") for name in registry.names(kind) if ":" in name}
    rows = [
        {
            "kind": p.component.kind,
            "name": p.component.name,
            "qualified_name": p.qualified_name,
            "shared": (p.component.kind, p.qualified_name) in shared,  # the bare name is ambiguous
            "distribution": p.distribution,
            "version": p.version,
            "plugin": p.plugin,
            "status": "ok",
            "error": None,
            "aliases": list(p.component.aliases),
            "parameters": [_parameter_row(param) for param in p.component.params],
            "doc": p.component.doc,
        }
        for p in registry.provided()
    ]
    rows += [
        {"kind": None, "name": b.plugin, "qualified_name": None, "shared": False, "distribution": b.distribution,
         "version": b.version, "plugin": b.plugin, "status": "broken", "error": b.error, "aliases": [],
         "parameters": [], "doc": ""}
        for b in registry.broken
    ]
    rows = _filtered(rows, getattr(args, "kind", None), getattr(args, "dist", None))
    if args.json:
        print(json.dumps(rows, indent=2), file=json_output())
        return 0
    console = tables.console()
    components = [r for r in rows if r["status"] == "ok"]
    tables.show(
        console, "regpipe components (a name several distributions provide is spelt DIST:NAME)",
        ["kind", "name", "what it is; parameters: type = default  (doc)", tables.Column("distribution", 1)],
        [[r["kind"], _shown_name(r),
          "\n".join([_first_line(r["doc"]) or "-"] + [_parameter_line(q) for q in r["parameters"]]),
          f"{r['distribution'] or r['plugin']} {r['version'] or ''}".strip()] for r in components], wide=args.wide)
    broken = [r for r in rows if r["status"] == "broken"]
    if broken:
        tables.show(console, "broken plugins (their components cannot be used)", ["plugin", "distribution", "error"],
                    [[r["plugin"], r["distribution"], r["error"]] for r in broken], wide=args.wide)
    return 0


def _filtered(rows: list[dict], kind: str | None, dist: str | None) -> list[dict]:
    """The rows of ``kind`` (broken plugins have none: left out then) and of distribution ``dist``."""
    if kind is not None:
        rows = [r for r in rows if r["kind"] == kind]
    if dist is not None:
        wanted = canonical_name(dist)
        rows = [r for r in rows if canonical_name(r["distribution"] or r["plugin"]) == wanted]
    return rows


def _first_line(doc: str) -> str:
    """A component's doc up to its first full stop (or line): the one line the table shows."""
    text = " ".join((doc or "").split())
    end = text.find(". ")
    return text if end < 0 else text[:end + 1]


def _parameter_row(param) -> dict[str, Any]:
    return {"name": param.name, "type": param.type_name(), "required": param.required,
            "default": None if param.required else _jsonable(param.default), "doc": param.doc}


def _parameter_line(row: dict[str, Any]) -> str:
    value = "required" if row["required"] else repr(row["default"])
    return f"{row['name']}: {row['type']} = {value}" + (f"  ({row['doc']})" if row["doc"] else "")


def _shown_name(row: dict[str, Any]) -> str:
    name = row["qualified_name"] if row["shared"] else row["name"]
    return f"{name} (also {', '.join(row['aliases'])})" if row["aliases"] else name


def _jsonable(value: Any) -> Any:
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else repr(value)
    return repr(value)


def cmd_datasets(args) -> int:
    if args.action == "fetch":
        dataset = datasets.get(args.name)
        found = datasets.path(args.name, download=True, progress=not args.json)
        if args.json:
            print(json.dumps({"name": dataset.name, "path": str(found)}), file=json_output())
        else:
            print(f"{dataset.name}: {found}")
        return 0
    rows = []
    for dataset in datasets.DATASETS.values():
        found = datasets.locate(dataset)
        rows.append({
            "name": dataset.name,
            "description": dataset.description,
            "points": dataset.points,
            "bundled": dataset.bundled,
            "path": None if found is None else str(found),
            "available": found is not None,
            "downloadable": dataset.download is not None,
        })
    if args.json:
        print(json.dumps(rows, indent=2), file=json_output())
        return 0
    tables.show(
        tables.console(), "regpipe datasets",
        ["name", tables.Column("points", 1), "where", "description"],
        [[r["name"], r["points"] or "", "bundled" if r["bundled"] else (r["path"] or
          ("not here: `regpipe datasets fetch`" if r["downloadable"] else f"not here: set ${datasets.DATA_DIR_ENV}")),
          r["description"]] for r in rows], wide=args.wide)
    return 0
