"""The component registry: plugins found through entry points, components by kind and name.

Loading follows pytest's model.  Every entry point in the ``regpipe`` group is
a plugin, regpipe's own built-ins included.  Set ``REGPIPE_DISABLE_PLUGIN_AUTOLOAD=1``
to load only regpipe's built-ins, plus the plugins named in ``REGPIPE_PLUGINS``
(comma separated entry-point names).  A plugin that fails to import or whose
hook raises is recorded as broken and the others load as usual.

Plugin code (imports, hooks, factories) runs through :func:`_call_plugin`: any
BaseException it raises, SystemExit included, is the plugin's failure, not the
end of the command, and what it prints goes to stderr so ``--json`` output
stays parseable.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
import threading
from collections.abc import Iterable
from importlib import metadata
from typing import Any

import attrs
import pluggy

from regpipe import hookspecs
from regpipe.component import Component
from regpipe.errors import PluginError, RegpipeError, SpecError, one_line
from regpipe.protocols import KINDS
from regpipe.spec import ComponentSpec, parse_spec

ENTRY_POINT_GROUP = "regpipe"
DISABLE_AUTOLOAD_ENV = "REGPIPE_DISABLE_PLUGIN_AUTOLOAD"
PLUGINS_ENV = "REGPIPE_PLUGINS"
_OWN_DISTRIBUTION = "regpipe"


@attrs.frozen
class Provided:
    """A component together with where it came from."""

    component: Component
    plugin: str
    distribution: str | None
    version: str | None


@attrs.frozen
class BrokenPlugin:
    plugin: str
    distribution: str | None
    version: str | None
    error: str


class Registry:
    """Components by (kind, name), and the plugins that failed."""

    def __init__(self) -> None:
        self.plugin_manager = pluggy.PluginManager(hookspecs.PROJECT)
        self.plugin_manager.add_hookspecs(hookspecs)
        self._provided: dict[tuple[str, str], Provided] = {}
        self._aliases: dict[tuple[str, str], str] = {}
        self._checked: dict[str, str | None] = {}  # plugin -> error of its regpipe_check, None when fine
        self.broken: list[BrokenPlugin] = []

    # loading ----------------------------------------------------------------
    def load_entry_points(self, *, autoload: bool | None = None, allowed: Iterable[str] | None = None) -> None:
        if autoload is None:
            autoload = os.environ.get(DISABLE_AUTOLOAD_ENV, "") in ("", "0")
        if allowed is None:
            allowed = [n.strip() for n in os.environ.get(PLUGINS_ENV, "").split(",") if n.strip()]
        allowed = set(allowed)
        pm = self.plugin_manager
        points = sorted(
            metadata.entry_points(group=ENTRY_POINT_GROUP),
            key=lambda ep: (_dist_name(ep) != _OWN_DISTRIBUTION, ep.name),
        )
        for ep in points:
            if not autoload and _dist_name(ep) != _OWN_DISTRIBUTION and ep.name not in allowed:
                pm.set_blocked(ep.name)
                continue
            _, exc = _call_plugin(pm.load_setuptools_entrypoints, ENTRY_POINT_GROUP, name=ep.name)
            if exc is not None:  # any failure of third-party code is reported, not raised
                self.broken.append(BrokenPlugin(ep.name, _dist_name(ep), _dist_version(ep), one_line(exc, with_type=True)))
                if pm.get_plugin(ep.name) is not None:
                    pm.unregister(name=ep.name)
        self._collect()

    def register_plugin(self, plugin: object, name: str) -> None:
        """Register a plugin object directly (no entry point), e.g. from a script."""
        _, exc = _call_plugin(self.plugin_manager.register, plugin, name=name)  # reads the plugin's attributes
        if exc is not None:
            raise PluginError(f"plugin {name!r} cannot be registered: {one_line(exc, with_type=True)}") from None
        self._collect(only=name)

    def _collect(self, only: str | None = None) -> None:
        pm = self.plugin_manager
        dists = {id(plugin): dist for plugin, dist in pm.list_plugin_distinfo()}
        for impl in pm.hook.regpipe_components.get_hookimpls():
            if only is not None and impl.plugin_name != only:
                continue
            dist = dists.get(id(impl.plugin))
            dist_name = dist.project_name if dist is not None else None
            version = dist.version if dist is not None else None
            components, exc = _call_plugin(impl.function)
            if exc is None and not (
                isinstance(components, (list, tuple)) and all(isinstance(c, Component) for c in components)
            ):
                exc = PluginError("regpipe_components() must return a list of regpipe.Component")
            if exc is not None:
                self.broken.append(BrokenPlugin(impl.plugin_name, dist_name, version, one_line(exc, with_type=True)))
                continue
            for component in components:
                try:
                    self.add(component, plugin=impl.plugin_name, distribution=dist_name, version=version)
                except PluginError as exc:  # a name clash loses that component only
                    self.broken.append(BrokenPlugin(impl.plugin_name, dist_name, version, str(exc)))

    def add(self, component: Component, *, plugin: str = "<python>", distribution=None, version=None) -> None:
        """Add one component; a name already taken for its kind is an error."""
        for name in (component.name, *component.aliases):
            key = (component.kind, name)
            if key in self._provided or key in self._aliases:
                owner = self._provided[(component.kind, self._aliases.get(key, name))].plugin
                raise PluginError(
                    f"{component.kind} name {name!r} of plugin {plugin!r} is already provided by plugin {owner!r}"
                )
        self._provided[(component.kind, component.name)] = Provided(component, plugin, distribution, version)
        for alias in component.aliases:
            self._aliases[(component.kind, alias)] = component.name

    def check(self, plugin: str) -> str | None:
        """Run the plugin's optional ``regpipe_check`` once; its error message, or None."""
        if plugin not in self._checked:
            self._checked[plugin] = None
            for impl in self.plugin_manager.hook.regpipe_check.get_hookimpls():
                if impl.plugin_name != plugin:
                    continue
                _, exc = _call_plugin(impl.function)
                if exc is not None:
                    error = one_line(exc, with_type=True)
                    self._checked[plugin] = error
                    mine = [p for p in self._provided.values() if p.plugin == plugin]
                    dist = (mine[0].distribution, mine[0].version) if mine else (None, None)
                    self.broken.append(BrokenPlugin(plugin, *dist, error))
        return self._checked[plugin]

    def check_all(self) -> None:
        for plugin in sorted({p.plugin for p in self._provided.values()}):
            self.check(plugin)

    # lookup -----------------------------------------------------------------
    def names(self, kind: str) -> list[str]:
        return sorted(name for k, name in self._provided if k == kind)

    def provided(self) -> list[Provided]:
        """Components of working plugins (those whose check failed are in ``broken``)."""
        return [p for key, p in sorted(self._provided.items()) if self._checked.get(p.plugin) is None]

    def lookup(self, kind: str, name: str) -> Provided:
        if kind not in KINDS:
            raise SpecError(f"unknown component kind {kind!r}; known kinds: {', '.join(KINDS)}")
        name = self._aliases.get((kind, name), name)
        try:
            return self._provided[(kind, name)]
        except KeyError:
            known = ", ".join(self.names(kind)) or "none"
            hint = ""
            if self.broken:
                hint = f" (broken plugins: {', '.join(b.plugin for b in self.broken)}; see `regpipe plugins`)"
            raise SpecError(f"unknown {kind} {name!r}; known {kind} names: {known}{hint}") from None

    def create(self, kind: str, spec: str | dict | ComponentSpec, *, where: str | None = None) -> Any:
        """Build a component from its spec, validating name and parameters."""
        where = where or kind
        prefix = "" if where == kind else f"{where}: "
        spec = parse_spec(spec, where=where)
        try:
            provided = self.lookup(kind, spec.name)
            values = provided.component.bind(spec.params)
        except SpecError as exc:
            raise SpecError(f"{prefix}{exc}") from None
        component = provided.component
        label = f"{kind} '{component.name}'"
        error = self.check(provided.plugin)
        if error is not None:
            raise PluginError(f"{label} cannot be used: its plugin {provided.plugin!r} is broken ({error})")
        instance, exc = _call_plugin(component.factory, **values)
        if isinstance(exc, (RegpipeError, TypeError, ValueError)):  # the component's own parameter checks
            raise SpecError(f"{prefix}{label}: {exc}") from None
        if exc is not None:
            raise PluginError(f"{label} of plugin {provided.plugin!r} failed to construct: {one_line(exc, with_type=True)}") from None
        protocol = KINDS[kind]
        if not isinstance(instance, protocol):
            raise PluginError(
                f"{label} of plugin {provided.plugin!r} returned a {type(instance).__name__}, "
                f"which is not a {protocol.__name__}"
            )
        return instance

    def resolve(self, kind: str, spec_or_object: Any, *, where: str | None = None) -> Any:
        """A ready component: objects satisfying the protocol pass through, specs are built."""
        if isinstance(spec_or_object, (str, dict, ComponentSpec)):
            return self.create(kind, spec_or_object, where=where)
        if isinstance(spec_or_object, KINDS[kind]):
            return spec_or_object
        raise SpecError(
            f"{where or kind}: expected a {kind} spec or an object with the {KINDS[kind].__name__} "
            f"methods, got {type(spec_or_object).__name__}"
        )


class _SigintWatch:
    """Notes whether a real SIGINT (the user's Ctrl-C) arrives while plugin code runs.

    The handler in place is kept and called, so Ctrl-C still raises where it
    did; only the note is added.  Signals reach the main thread alone: in any
    other thread, or when SIGINT is ignored or left to the OS, nothing is
    installed and no KeyboardInterrupt can come from the user.
    """

    def __init__(self) -> None:
        self.received = False
        self._previous = None

    def __enter__(self) -> _SigintWatch:
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            if callable(previous):
                self._previous = previous
                signal.signal(signal.SIGINT, self._note)
        return self

    def _note(self, signum, frame) -> None:
        self.received = True
        self._previous(signum, frame)

    def __exit__(self, *exc_info) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def _call_plugin(function, *args, **kwargs) -> tuple[Any, BaseException | None]:
    """``(function(...), None)``, or ``(None, exc)`` for anything plugin code raised.

    BaseException, not Exception: a plugin's SystemExit or GeneratorExit must
    not end the command.  The one exception that propagates is the user's
    Ctrl-C, told apart by a real SIGINT arriving meanwhile; a KeyboardInterrupt
    raised with no SIGINT is the plugin's own doing and counts as its failure.
    The plugin's prints go to stderr: stdout may be ``--json`` output.
    """
    with _SigintWatch() as watch:
        try:
            with contextlib.redirect_stdout(sys.stderr):
                return function(*args, **kwargs), None
        except BaseException as exc:
            if watch.received and isinstance(exc, KeyboardInterrupt):
                raise
            return None, exc


def _dist_name(ep: metadata.EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return dist.metadata["Name"] if dist is not None else None


def _dist_version(ep: metadata.EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return dist.version if dist is not None else None


@functools.lru_cache(maxsize=1)
def default_registry() -> Registry:
    """The process-wide registry, loaded from entry points on first use."""
    registry = Registry()
    registry.load_entry_points()
    return registry
