"""Component specs: how a component is named in Python, on the CLI and in configs.

Three spellings, one meaning::

    "voxel"                                 # defaults
    "voxel(size=0.005)"                     # Python literals, never evaluated as code
    {"name": "voxel", "size": 0.005}        # a mapping, as a TOML table gives it

A name two distributions provide is qualified by the distribution's name:
``"regpipe-example-plugin:example-farthest-point"`` (``"regpipe:voxel"`` for a built-in).
"""

from __future__ import annotations

import ast
import math
import io
import re
import tokenize
from collections.abc import Mapping
from typing import Any

import attrs

from regpipe.errors import SpecError

NAME_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]*")
#: A component name in a spec: NAME, or DIST:NAME to pick the one distribution DIST provides.
SPEC_NAME_PATTERN = re.compile(r"(?:[A-Za-z0-9][A-Za-z0-9_.\-]*:)?[A-Za-z_][A-Za-z0-9_.\-]*")
_SPEC_PATTERN = re.compile(r"\s*(?P<name>[^\s()]+)\s*(?:\((?P<args>.*)\))?\s*", re.DOTALL)


@attrs.frozen
class ComponentSpec:
    """A component name (NAME or DIST:NAME) plus keyword parameters."""

    name: str
    params: Mapping[str, Any] = attrs.field(factory=dict, converter=dict)

    def __str__(self) -> str:
        if not self.params:
            return self.name
        args = ", ".join(f"{key}={value!r}" for key, value in self.params.items())
        return f"{self.name}({args})"


#: Longer spec strings are refused before parsing (nothing a component takes needs more).
MAX_SPEC_LENGTH = 10_000


def _literal(node: ast.expr, key: str, text: str) -> Any:
    if isinstance(node, ast.Name) and node.id == "inf":  # a bound that is off: TOML writes it inf too
        return math.inf
    try:
        return ast.literal_eval(node)
    except (ValueError, TypeError, RecursionError, MemoryError):  # TypeError: {[1]: 2}, an unhashable key
        raise SpecError(
            f"spec {text!r}: value of {key!r} is not a Python literal "
            f"(numbers, inf, strings, True/False/None, lists, tuples, dicts)"
        ) from None


def _one_call(args: str, text: str) -> ast.Call:
    """``args`` parsed as the argument list of exactly one call.

    The pattern's greedy ``(...)`` also matches ``random(n=10)(ratio=0.5)``,
    ``f(n=1).x(y=2)`` or a trailing ``# comment``: parsed as they stand, a later
    call or a comment would silently replace or drop parameters, so anything
    but the one call ``f(...)`` is refused.
    """
    source = f"f({args})"
    try:
        call = ast.parse(source, mode="eval").body
        tokens = tokenize.generate_tokens(io.StringIO(source).readline)
        commented = any(token.type == tokenize.COMMENT for token in tokens)
    except (SyntaxError, ValueError, RecursionError, MemoryError, tokenize.TokenError):  # RecursionError: "n=-----...5"
        raise SpecError(f"spec {text!r}: cannot parse the parameters; expected key=value, ...") from None
    if commented or not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "f"):
        raise SpecError(
            f"spec {text!r}: expected NAME or NAME(key=value, ...): one parameter list, "
            "no chained calls, attributes, subscripts or comments"
        )
    return call


def _parse_text(text: str) -> ComponentSpec:
    if len(text) > MAX_SPEC_LENGTH:
        raise SpecError(f"spec {text[:40]!r}...: {len(text)} characters, more than the {MAX_SPEC_LENGTH} allowed")
    match = _SPEC_PATTERN.fullmatch(text)
    if not match or not SPEC_NAME_PATTERN.fullmatch(match["name"]):
        raise SpecError(f"spec {text!r}: expected NAME or NAME(key=value, ...), NAME optionally as DIST:NAME")
    name, args = match["name"], match["args"]
    if args is None or not args.strip():
        return ComponentSpec(name)
    call = _one_call(args, text)
    if call.args or any(k.arg is None for k in call.keywords):
        raise SpecError(f"spec {text!r}: parameters must be given as key=value")
    params = {}
    for keyword in call.keywords:
        if keyword.arg in params:
            raise SpecError(f"spec {text!r}: parameter {keyword.arg!r} given twice")
        params[keyword.arg] = _literal(keyword.value, keyword.arg, text)
    return ComponentSpec(name, params)


def parse_spec(value: str | Mapping[str, Any] | ComponentSpec, *, where: str = "spec") -> ComponentSpec:
    """Read any of the three spellings; ``where`` names the key path in errors."""
    if isinstance(value, ComponentSpec):
        return value
    if isinstance(value, str):
        try:
            return _parse_text(value)
        except SpecError as exc:
            raise SpecError(f"{where}: {exc}") from None
    if isinstance(value, Mapping):
        if "name" not in value:
            raise SpecError(f"{where}: a component table needs a 'name' key, got keys {sorted(value)}")
        name = value["name"]
        if not isinstance(name, str) or not SPEC_NAME_PATTERN.fullmatch(name):
            raise SpecError(f"{where}.name: expected a component name, got {name!r}")
        return ComponentSpec(name, {k: v for k, v in value.items() if k != "name"})
    raise SpecError(f"{where}: expected a component spec (string or table), got {type(value).__name__}")
