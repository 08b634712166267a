"""Component declarations: a named factory of one kind, with its parameters.

Parameters are read from the factory's signature (for attrs classes, from
their fields, whose ``metadata={"doc": ...}`` documents them), so the defaults
live in one place: the component's own code.
"""

from __future__ import annotations

import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any

import attrs

from regpipe.errors import SpecError
from regpipe.protocols import KINDS
from regpipe.spec import NAME_PATTERN


class _Required:
    def __repr__(self) -> str:
        return "<required>"


REQUIRED: Any = _Required()


@attrs.frozen
class Param:
    """One keyword parameter of a component."""

    name: str
    default: Any = REQUIRED
    annotation: Any = None  # a type, Optional[...] or Literal[...]; None: not checked
    doc: str = ""
    infinite: bool = False  # inf is a value it takes (a bound that is off: attrs metadata {"infinite": True})

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def accepts(self, value: Any) -> bool:
        return _matches(value, self.annotation)

    def type_name(self) -> str:
        return _type_name(self.annotation)


def _matches(value: Any, annotation: Any) -> bool:
    if annotation is None or annotation is Any:
        return True
    if annotation is type(None):
        return value is None
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return value in typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, arg) for arg in typing.get_args(annotation))
    if origin in (tuple, list):
        return isinstance(value, (tuple, list))
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(annotation, type):
        return isinstance(value, annotation)
    return True


def _type_name(annotation: Any) -> str:
    if annotation is None:
        return "any"
    if annotation is type(None):
        return "None"
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    return getattr(annotation, "__name__", str(annotation))


def params_of(factory: Callable[..., Any]) -> tuple[Param, ...]:
    """The keyword parameters a factory accepts, with defaults, types and docs."""
    docs: dict[str, str] = {}
    infinite: set[str] = set()
    if attrs.has(factory):
        docs = {f.name: f.metadata.get("doc", "") for f in attrs.fields(factory)}
        infinite = {f.name for f in attrs.fields(factory) if f.metadata.get("infinite")}
    annotated = factory.__init__ if inspect.isclass(factory) and not attrs.has(factory) else factory
    try:
        hints = typing.get_type_hints(annotated)
    except Exception:  # unresolvable annotations: skip type checks, keep the names
        hints = {}
    params = []
    for p in inspect.signature(factory).parameters.values():
        if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) or p.name.startswith("_"):
            continue
        default = REQUIRED if p.default is p.empty else p.default
        if isinstance(default, attrs.Factory):  # attrs shows factories, not values
            default = default.factory()
        params.append(Param(p.name, default, hints.get(p.name), docs.get(p.name, ""), p.name in infinite))
    return tuple(params)


#: The integers a parameter may hold: a C int64 / long, so none overflows on its way into compiled code.
INT_MIN, INT_MAX = -(2**63), 2**63 - 1


def _out_of_range(value: Any) -> str | None:
    """Why ``value``, or a number inside it, cannot be handed to C code; None when it can.

    Integers must fit in 64 bits and floats must be finite (NaN and inf make no
    sense as a size, count or tolerance); lists, tuples and dicts are searched.
    """
    pending, seen = [value], set()
    while pending:  # a loop, not recursion: a deeply nested list from Python must not overflow the stack
        item = pending.pop()
        if isinstance(item, int) and not isinstance(item, bool) and not INT_MIN <= item <= INT_MAX:
            return f"{_shown(item)} does not fit in a 64-bit integer (-2**63 .. 2**63 - 1)"
        if isinstance(item, float) and not math.isfinite(item):
            return f"{item!r} is not a finite number"
        if isinstance(item, (list, tuple, set, frozenset, Mapping)) and id(item) not in seen:
            seen.add(id(item))
            pending.extend([*item.keys(), *item.values()] if isinstance(item, Mapping) else item)
    return None


def _shown(value: Any) -> str:
    """``repr(value)``, except for huge integers (thousands of digits, which repr may even refuse)."""
    if isinstance(value, int) and value.bit_length() > 128:
        return f"an integer of {value.bit_length()} bits"
    try:
        text = repr(value)
    except ValueError:  # a huge integer inside a list: Python limits int-to-text conversions
        return f"a {type(value).__name__} holding an integer too long to print"
    return text if len(text) <= 200 else f"{text[:200]}..."


def _check_kind(instance, attribute, value) -> None:
    if value not in KINDS:
        raise ValueError(f"kind must be one of {sorted(KINDS)}, got {value!r}")


def _check_name(instance, attribute, value) -> None:
    if not isinstance(value, str) or not NAME_PATTERN.fullmatch(value):
        raise ValueError(f"component name must match {NAME_PATTERN.pattern}, got {value!r}")


@attrs.frozen
class Component:
    """A named factory: ``factory(**params)`` returns a sampler, index or registrar."""

    kind: str = attrs.field(validator=_check_kind)
    name: str = attrs.field(validator=_check_name)
    factory: Callable[..., Any] = attrs.field(validator=attrs.validators.is_callable())
    params: tuple[Param, ...] = attrs.field(converter=tuple)
    doc: str = ""
    aliases: tuple[str, ...] = attrs.field(default=(), converter=tuple)

    @params.default
    def _params_from_factory(self):
        return params_of(self.factory)

    def __attrs_post_init__(self) -> None:
        if not self.doc:
            first = (inspect.getdoc(self.factory) or "").strip().splitlines()
            object.__setattr__(self, "doc", first[0] if first else "")
        for alias in self.aliases:
            _check_name(self, None, alias)

    def bind(self, given: Mapping[str, Any]) -> dict[str, Any]:
        """Check given parameters against the declaration; return the full set."""
        known = {p.name: p for p in self.params}
        accepted = ", ".join(f"{p.name}: {p.type_name()} = {p.default!r}" for p in self.params) or "none"
        label = f"{self.kind} '{self.name}'"
        for key in given:
            if key not in known:
                raise SpecError(f"{label} has no parameter {key!r}; accepted parameters: {accepted}")
        values = {}
        for param in self.params:
            if param.name in given:
                value = given[param.name]
                if not param.accepts(value):
                    raise SpecError(
                        f"{label}: parameter {param.name!r} must be {param.type_name()}, got {_shown(value)}"
                    )
                problem = None if param.infinite and value == math.inf else _out_of_range(value)
                if problem is not None:
                    takes_none = param.annotation is not None and param.accepts(None)
                    hint = " (None means no limit here)" if isinstance(value, float) and takes_none else ""
                    raise SpecError(f"{label}: parameter {param.name!r}: {problem}{hint}")
                values[param.name] = value
            elif param.required:
                raise SpecError(f"{label}: parameter {param.name!r} is required; accepted parameters: {accepted}")
        return values
