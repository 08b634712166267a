"""Every signature the plugin author's docs show is the code's, and their Python blocks run.

The docs mark signatures in fenced blocks whose info string is ``python signatures``: one
``qualified.name(parameters) [-> return]`` per line (``#`` comments allowed), the name importable
(``regpipe.kit.best_fit_transform``; a method as ``Class.method``, with ``self``).  Inline code spans
of the same form whose name starts with ``regpipe.`` are checked too.  A shown signature must agree
with ``inspect.signature`` exactly: the same parameters in the same order, of the same kinds
(positional, ``*args``, keyword-only after ``*``, ``**kwargs``), with the same defaults (``=...``
stands for a default not spelled out); an annotation, where one is shown, must be the code's.

The docs' other ``python`` blocks run: those that are one of the example plugin's files must be
that file exactly, and components the rest declare (the templates) pass regpipe's conformance
checks.  ``python skip`` blocks are fragments, not run.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "docs" / "writing-plugins.md", ROOT / "docs" / "architecture.md"]
PLUGIN = ROOT / "examples" / "regpipe-example-plugin" / "regpipe_example_plugin"
SHOWN_WHOLE = [PLUGIN / "farthest.py", PLUGIN / "trimmed.py"]  # writing-plugins.md shows these files in full

FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.M | re.S)
SIGNATURE = re.compile(r"^(?P<name>[A-Za-z_][\w.]*)\((?P<params>.*)\)\s*(?:->\s*(?P<returns>.+?))?\s*$")
ANY_DEFAULT = object()  # "=..." in a doc: some default, not spelled out


# reading the docs ---------------------------------------------------------------------------------------------
def fenced_blocks(text: str) -> list[tuple[str, str, int]]:
    """(info string, body, line number of the body's first line) of every fenced code block."""
    return [(m.group(1).strip(), m.group(2), text.count("\n", 0, m.start(2)) + 1) for m in FENCE.finditer(text)]


def signature_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, signature) of every marked signature: lines of ``python signatures`` blocks, and inline
    code spans outside blocks that read ``regpipe.NAME(...)``."""
    text = path.read_text()
    found = []
    for info, body, first in fenced_blocks(text):
        if info.split() == ["python", "signatures"]:
            for offset, line in enumerate(body.splitlines()):
                line = line.split("  #")[0].strip()
                if line and not line.startswith("#"):
                    found.append((first + offset, line))
    prose = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)  # keep line numbers
    for number, line in enumerate(prose.splitlines(), start=1):
        for span in re.findall(r"`([^`\n]+)`", line):
            if span.startswith("regpipe.") and SIGNATURE.match(span) and _parses(span):
                found.append((number, span))
    return found


def _parses(signature: str) -> bool:
    try:
        parse_signature(signature)
    except SyntaxError:  # a call with values, not a signature
        return False
    return True


def parse_signature(signature: str) -> tuple[str, ast.arguments, str | None]:
    """The qualified name, the parameters (as a def's) and the return annotation shown (or None)."""
    match = SIGNATURE.match(signature)
    if not match:
        raise SyntaxError(f"not NAME(PARAMETERS) [-> RETURN]: {signature!r}")
    returns = match.group("returns")
    tree = ast.parse(f"def _({match.group('params')}){' -> ' + returns if returns else ''}: pass")
    return match.group("name"), tree.body[0].args, returns


def resolve(qualified: str):
    """The object a dotted name names, as the expression would in Python: attributes first, then submodules.

    (``regpipe.testing.cli`` is the function the package exports, not its module of the same name.)
    """
    first, *rest = qualified.split(".")
    target = importlib.import_module(first)
    for depth, attribute in enumerate(rest, start=2):
        if not hasattr(target, attribute) and inspect.ismodule(target):
            try:
                importlib.import_module(".".join(qualified.split(".")[:depth]))
            except ModuleNotFoundError:
                pass  # getattr below names what is missing
        target = getattr(target, attribute)
    return target


# comparing -----------------------------------------------------------------------------------------------------
P = inspect.Parameter


def shown_parameters(args: ast.arguments) -> list[tuple[str, object, object, str | None]]:
    """(name, kind, default, annotation source) of each parameter shown, in order; default P.empty when none."""
    positional = [(a, P.POSITIONAL_ONLY) for a in args.posonlyargs] + [(a, P.POSITIONAL_OR_KEYWORD) for a in args.args]
    defaults = [P.empty] * (len(positional) - len(args.defaults)) + list(args.defaults)
    shown = [(a, kind, default) for (a, kind), default in zip(positional, defaults)]
    if args.vararg:
        shown.append((args.vararg, P.VAR_POSITIONAL, P.empty))
    shown += [(a, P.KEYWORD_ONLY, P.empty if d is None else d) for a, d in zip(args.kwonlyargs, args.kw_defaults)]
    if args.kwarg:
        shown.append((args.kwarg, P.VAR_KEYWORD, P.empty))
    return [(a.arg, kind, _default(d), ast.unparse(a.annotation) if a.annotation else None) for a, kind, d in shown]


def _default(node):
    if node is P.empty:
        return P.empty
    if isinstance(node, ast.Constant) and node.value is Ellipsis:
        return ANY_DEFAULT
    try:
        return ast.literal_eval(node)
    except ValueError:
        return _Source(ast.unparse(node))


class _Source(str):
    """A default shown as an expression that is no literal: compared with the real default's repr."""


def _same_default(shown, real) -> bool:
    if shown is ANY_DEFAULT:
        return real is not P.empty
    if shown is P.empty or real is P.empty:
        return shown is real
    if isinstance(shown, _Source):
        return repr(real) == shown
    return type(shown) is type(real) and shown == real


def _same_annotation(shown: str, real) -> bool:
    if real is P.empty:
        return False
    if isinstance(real, str):  # postponed annotations (from __future__ import annotations): the source text
        try:
            return ast.unparse(ast.parse(real, mode="eval")) == shown
        except SyntaxError:
            return real == shown
    names = {inspect.formatannotation(real), getattr(real, "__name__", None), getattr(real, "__qualname__", None)}
    return shown in names


def mismatches(signature: str) -> list[str]:
    """How ``signature`` (as a doc shows it) differs from the code; empty when it agrees exactly."""
    name, args, returns = parse_signature(signature)
    real = inspect.signature(resolve(name))
    shown = shown_parameters(args)
    actual = list(real.parameters.values())
    problems = []
    if [s[0] for s in shown] != [p.name for p in actual]:
        problems.append(f"parameters {[s[0] for s in shown]} but the code has {[p.name for p in actual]}")
    for (shown_name, kind, default, annotation), parameter in zip(shown, actual):
        if shown_name != parameter.name:
            continue
        if kind is not parameter.kind:
            problems.append(f"{shown_name!r} shown as {kind.description}, is {parameter.kind.description}")
        if not _same_default(default, parameter.default):
            real_default = "none" if parameter.default is P.empty else repr(parameter.default)
            shown_default = "none" if default is P.empty else ("..." if default is ANY_DEFAULT else repr(default))
            problems.append(f"{shown_name!r}: default {shown_default} shown, the code's is {real_default}")
        if annotation is not None and not _same_annotation(annotation, parameter.annotation):
            problems.append(f"{shown_name!r}: annotation {annotation!r} shown, the code's is {parameter.annotation!r}")
    shown_returns = None if returns is None else ast.unparse(ast.parse(returns, mode="eval"))
    if shown_returns is not None and not _same_annotation(shown_returns, real.return_annotation):
        problems.append(f"returns {returns!r} shown, the code's annotation is {real.return_annotation!r}")
    return problems


# the docs' signatures -----------------------------------------------------------------------------------------
MARKED = [(doc, number, line) for doc in DOCS for number, line in signature_lines(doc)]


@pytest.mark.parametrize("doc, number, signature", MARKED,
                         ids=[f"{doc.name}:{number}:{line.split('(')[0]}" for doc, number, line in MARKED])
def test_the_signature_shown_is_the_code(doc, number, signature):
    problems = mismatches(signature)
    assert not problems, f"{doc.relative_to(ROOT)}:{number}: {signature}\n  " + "\n  ".join(problems)


def test_the_plugin_guide_shows_its_signatures_in_checked_form():
    shown = {line.split("(")[0] for _, line in signature_lines(DOCS[0])}
    assert len(shown) >= 40, sorted(shown)  # a guide rewritten without the marked blocks fails here
    for needed in ("regpipe.kit.best_fit_transform", "regpipe.kit.ICPLoop.weigh", "regpipe.protocols.BuiltIndex.query",
                   "regpipe.IterationRecord", "regpipe.testing.parametrize_with_checks",
                   "regpipe.kit.warmup.exercise_index"):
        assert needed in shown


# the checker itself: a wrong signature must fail ----------------------------------------------------------------
def test_a_right_signature_passes():
    assert mismatches("regpipe.kit.best_fit_transform(source, target, weights=None)") == []
    assert mismatches("regpipe.kit.best_fit_transform(source, target, weights=None)"
                      " -> tuple[np.ndarray, np.ndarray]") == []
    assert mismatches("regpipe.Component(kind, name, factory, params=..., doc='', aliases=())") == []


@pytest.mark.parametrize("wrong, complaint", [
    ("regpipe.kit.best_fit_transform(source, target)", "parameters"),  # one left out
    ("regpipe.kit.best_fit_transform(source, target, weights=None, scale=False)", "parameters"),  # one made up
    ("regpipe.kit.best_fit_transform(target, source, weights=None)", "parameters"),  # order
    ("regpipe.kit.best_fit_transform(source, target, weights=1.0)", "default"),  # wrong default
    ("regpipe.kit.best_fit_transform(source, target, weights)", "default"),  # default left out
    ("regpipe.kit.best_fit_transform(source, target=None, weights=None)", "default"),  # default made up
    ("regpipe.kit.best_fit_transform(source, target, *, weights=None)", "keyword-only"),  # wrong kind
    ("regpipe.testing.check_registrar(component, registry=None, max_rotation_error_deg=0.5)", "keyword-only"),
    ("regpipe.kit.ICPLoop(*, max_correspondence_distance=None, initial_correspondence_distance=None, "
     "correspondence_spacings=3.0, initial_correspondence_rel=0.1, max_iterations=20, relative_rmse=1e-06, "
     "relative_fitness=1e-06, min_motion_rel=1e-09, min_motion_bound=0.0, max_time_s=None, wide_points=0)", "default"),
    ("regpipe.kit.check_hint(hint: int, queries, targets)", "annotation"),
    ("regpipe.kit.best_fit_transform(source, target, weights=None) -> float", "returns"),
    ("regpipe.Component(kind, name, factory)", "parameters"),  # partial: not exact
])
def test_a_wrong_signature_fails(wrong, complaint):
    problems = mismatches(wrong)
    assert problems and complaint in " ".join(problems), problems


def test_a_name_that_is_not_there_fails():
    for missing in ("regpipe.kit.no_such_function(points)", "regpipe.no_such_module.function(points)"):
        with pytest.raises(AttributeError):
            mismatches(missing)
    assert inspect.isfunction(resolve("regpipe.testing.cli"))  # the package's function, not its module


def test_marked_forms_are_found(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("Call `regpipe.kit.nearest(index, points)` or `regpipe.create(\"sampler\", \"voxel\")`.\n\n"
                   "```python signatures\n# a comment\nregpipe.kit.positive(instance, attribute, value)  # note\n```\n"
                   "```python\nregpipe.kit.positive(1, 2, 3)\n```\n")
    found = signature_lines(doc)
    assert found == [(5, "regpipe.kit.positive(instance, attribute, value)"), (1, "regpipe.kit.nearest(index, points)")]
    assert mismatches(found[1][1])  # the inline one is wrong: max_distance and hint left out


# the docs' Python blocks -----------------------------------------------------------------------------------------
def python_blocks(path: Path) -> list[tuple[int, str]]:
    return [(first, body) for info, body, first in fenced_blocks(path.read_text()) if info == "python"]


def test_the_files_shown_whole_are_the_plugins():
    bodies = [body for _, body in python_blocks(DOCS[0])]
    for path in SHOWN_WHOLE:
        assert path.read_text() in bodies, f"docs/writing-plugins.md no longer shows {path.name} as it is"


RUNNABLE = [(doc, first, body) for doc in DOCS for first, body in python_blocks(doc)
            if body not in {path.read_text() for path in SHOWN_WHOLE}]


@pytest.mark.parametrize("doc, first, body", RUNNABLE, ids=[f"{doc.name}:{first}" for doc, first, _ in RUNNABLE])
def test_the_python_block_runs_and_its_components_keep_their_contracts(doc, first, body):
    from regpipe.testing import check_coarse, check_index, check_registrar, check_sampler

    namespace = {"__name__": f"doc_block_{first}"}
    exec(compile(body, f"{doc.relative_to(ROOT)}:{first}", "exec"), namespace)
    hook = namespace.get("regpipe_components")
    for component in hook() if hook else ():
        check = {"sampler": check_sampler, "index": check_index, "registrar": check_registrar}[component.kind]
        if "coarse" in component.name:  # the guide's coarse template keeps the coarse checks too
            check = check_coarse
        check(component.factory())  # templates have defaults for every parameter
