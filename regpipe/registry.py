"""The component registry: built-ins by module name, plugins through entry points, components by kind and name.

Loading follows pytest's model.  regpipe's own built-ins are plugins imported
by module name (:data:`BUILTIN_PLUGINS`), so a new built-in module needs no
reinstall; every entry point in the ``regpipe`` group is a third-party
plugin.  Set ``REGPIPE_DISABLE_PLUGIN_AUTOLOAD=1`` to load only the built-ins,
plus the plugins named in ``REGPIPE_PLUGINS`` (comma separated entry-point
names).  A plugin that fails to import or whose hook raises is recorded as
broken and the others load as usual.

A name two distributions provide is theirs to share: the bare name is then an
error naming both, and ``DIST:NAME`` picks one (``regpipe:voxel`` is the
built-in).  Within one distribution a name is given once.

Plugin code (imports, hooks, factories) runs through
:func:`regpipe.plugin_calls.call_plugin`: any BaseException it raises,
SystemExit included, is the plugin's failure, not the end of the command, and
what it prints goes to stderr so ``--json`` output stays parseable.  Hooks are called one plugin at a time, not through pluggy's
hook caller, so one plugin's failure cannot hide another's components.
"""

from __future__ import annotations

import functools
import importlib
import os
import re
from collections.abc import Iterable
from importlib import metadata
from typing import Any

import attrs
import pluggy

from regpipe import hookspecs
from regpipe.component import Component
from regpipe.errors import PluginError, RegpipeError, SpecError, one_line
from regpipe.plugin_calls import call_plugin
from regpipe.protocols import KINDS
from regpipe.spec import ComponentSpec, parse_spec

ENTRY_POINT_GROUP = "regpipe"
DISABLE_AUTOLOAD_ENV = "REGPIPE_DISABLE_PLUGIN_AUTOLOAD"
PLUGINS_ENV = "REGPIPE_PLUGINS"
OWN_DISTRIBUTION = "regpipe"

#: regpipe's own plugins, name -> module, in loading order: one module per component family, by role
#: (regpipe/builtins/{samplers,indexes,registrars,coarse}/).  Imported by name, as pytest imports its own.
BUILTIN_PLUGINS = {
    "builtin-samplers": "regpipe.builtins.samplers.basic",
    "builtin-surface": "regpipe.builtins.samplers.surface",
    "builtin-lloyd": "regpipe.builtins.samplers.lloyd",
    "builtin-kdtree": "regpipe.builtins.indexes.kdtree",
    "builtin-brute": "regpipe.builtins.indexes.brute",
    "builtin-delaunay": "regpipe.builtins.indexes.delaunay",
    "builtin-warm-kdtree": "regpipe.builtins.indexes.warm_kdtree",
    "builtin-icp": "regpipe.builtins.registrars.icp",
    "builtin-icp-plane": "regpipe.builtins.registrars.icp_plane",
    "builtin-gicp": "regpipe.builtins.registrars.gicp",
    "builtin-fpfh-ransac": "regpipe.builtins.coarse.ransac",
    "builtin-fpfh-gnc": "regpipe.builtins.coarse.gnc",
}


@attrs.frozen
class Origin:
    """Where a plugin came from: its distribution (None for one registered from Python) and version."""

    distribution: str | None = None
    version: str | None = None


@attrs.frozen
class Provided:
    """A component together with where it came from."""

    component: Component
    plugin: str
    distribution: str | None
    version: str | None

    @property
    def provider(self) -> str:
        """The name that qualifies this component in a spec: its distribution, or its plugin without one."""
        return self.distribution or self.plugin

    @property
    def qualified_name(self) -> str:
        return f"{self.provider}:{self.component.name}"


@attrs.frozen
class BrokenPlugin:
    plugin: str
    distribution: str | None
    version: str | None
    error: str


def canonical_name(name: str) -> str:
    """A distribution name as packaging compares them (PEP 503): case, '-', '_' and '.' do not matter."""
    return re.sub(r"[-_.]+", "-", name).lower()


class Registry:
    """Components by (kind, name), and the plugins that failed."""

    def __init__(self) -> None:
        self.plugin_manager = pluggy.PluginManager(hookspecs.PROJECT)
        self.plugin_manager.add_hookspecs(hookspecs)
        self._by_name: dict[tuple[str, str], list[Provided]] = {}  # (kind, name or alias) -> its providers
        self._origins: dict[str, Origin] = {}  # plugin name -> where it came from
        self._checked: dict[str, str | None] = {}  # plugin -> error of its regpipe_check, None when fine
        self.broken: list[BrokenPlugin] = []

    # loading ----------------------------------------------------------------
    def load_builtins(self) -> None:
        """Register regpipe's built-in plugins, by module name."""
        origin = Origin(OWN_DISTRIBUTION, _own_version())
        for name, module in BUILTIN_PLUGINS.items():
            self._register(name, origin, lambda module=module: importlib.import_module(module))

    def load_entry_points(self, *, autoload: bool | None = None, allowed: Iterable[str] | None = None) -> None:
        """Register the built-ins, then the plugins of the ``regpipe`` entry-point group."""
        if autoload is None:
            autoload = os.environ.get(DISABLE_AUTOLOAD_ENV, "") in ("", "0")
        if allowed is None:
            allowed = [n.strip() for n in os.environ.get(PLUGINS_ENV, "").split(",") if n.strip()]
        allowed = set(allowed)
        self.load_builtins()
        for ep in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda ep: ep.name):
            origin = Origin(_dist_name(ep), _dist_version(ep))
            if origin.distribution == OWN_DISTRIBUTION:  # the metadata of an install from before built-ins were modules
                continue
            if autoload or ep.name in allowed:
                self._register(ep.name, origin, ep.load)

    def register_plugin(self, plugin: object, name: str) -> None:
        """Register a plugin object directly (no entry point), e.g. from a script."""
        _, exc = call_plugin(self.plugin_manager.register, plugin, name=name)  # reads the plugin's attributes
        if exc is not None:
            raise PluginError(f"plugin {name!r} cannot be registered: {one_line(exc, with_type=True)}") from None
        self._origins[name] = Origin()
        self._collect(name)

    def _register(self, name: str, origin: Origin, load) -> None:
        """Import a plugin (``load()`` returns its module) and collect its components; failures mark it broken."""
        if self.plugin_manager.has_plugin(name):
            return  # loaded already (load_entry_points called twice)
        self._origins[name] = origin
        plugin, exc = call_plugin(load)
        if exc is None:
            _, exc = call_plugin(self.plugin_manager.register, plugin, name=name)
        if exc is not None:  # any failure of third-party code is reported, not raised
            self._broken(name, one_line(exc, with_type=True))
            if self.plugin_manager.has_plugin(name):
                self.plugin_manager.unregister(name=name)
            return
        self._collect(name)

    def _collect(self, name: str) -> None:
        origin = self._origins[name]
        for impl in self.plugin_manager.hook.regpipe_components.get_hookimpls():
            if impl.plugin_name != name:
                continue
            components, exc = call_plugin(impl.function)
            if exc is None and not (
                isinstance(components, (list, tuple)) and all(isinstance(c, Component) for c in components)
            ):
                exc = PluginError("regpipe_components() must return a list of regpipe.Component")
            if exc is not None:
                self._broken(name, one_line(exc, with_type=True))
                continue
            for component in components:
                try:
                    self.add(component, plugin=name, distribution=origin.distribution, version=origin.version)
                except PluginError as exc:  # a clash inside one distribution loses that component only
                    self._broken(name, str(exc))

    def _broken(self, plugin: str, error: str) -> None:
        origin = self._origins.get(plugin, Origin())
        self.broken.append(BrokenPlugin(plugin, origin.distribution, origin.version, error))

    def add(self, component: Component, *, plugin: str = "python", distribution=None, version=None) -> None:
        """Add one component.  A name its provider (distribution, or plugin without one) already gives is an error.

        Another distribution may give the same name: both are kept, and only
        their qualified names (DIST:NAME) pick one.
        """
        provided = Provided(component, plugin, distribution, version)
        for name in (component.name, *component.aliases):
            for other in self._by_name.get((component.kind, name), ()):
                if canonical_name(other.provider) == canonical_name(provided.provider):
                    raise PluginError(
                        f"{component.kind} name {name!r} of plugin {plugin!r} is already provided by plugin "
                        f"{other.plugin!r} of the same distribution ({provided.provider})"
                    )
        for name in (component.name, *component.aliases):
            self._by_name.setdefault((component.kind, name), []).append(provided)

    def check(self, plugin: str) -> str | None:
        """Run the plugin's optional ``regpipe_check`` once; its error message, or None."""
        if plugin not in self._checked:
            self._checked[plugin] = None
            for impl in self.plugin_manager.hook.regpipe_check.get_hookimpls():
                if impl.plugin_name != plugin:
                    continue
                _, exc = call_plugin(impl.function)
                if exc is not None:
                    self._checked[plugin] = one_line(exc, with_type=True)
                    self._broken(plugin, self._checked[plugin])
        return self._checked[plugin]

    def check_all(self) -> None:
        for plugin in sorted({p.plugin for p in self._all()}):
            self.check(plugin)

    # lookup -----------------------------------------------------------------
    def _all(self) -> list[Provided]:
        """Every component once (aliases point at the same entries), by kind, name and provider."""
        unique = {id(p): p for providers in self._by_name.values() for p in providers}
        return sorted(unique.values(), key=lambda p: (p.component.kind, p.component.name, p.provider))

    def names(self, kind: str) -> list[str]:
        """The names of ``kind``: bare where one provider gives it, DIST:NAME for each where several do."""
        out = set()
        for p in self._all():
            if p.component.kind == kind:
                shared = len(self._by_name[(kind, p.component.name)]) > 1
                out.add(p.qualified_name if shared else p.component.name)
        return sorted(out)

    def provided(self) -> list[Provided]:
        """Components of working plugins (those whose check failed are in ``broken``)."""
        return [p for p in self._all() if self._checked.get(p.plugin) is None]

    def lookup(self, kind: str, name: str) -> Provided:
        """The component ``name`` (NAME or DIST:NAME) of ``kind``; a SpecError says what is known instead."""
        if kind not in KINDS:
            raise SpecError(f"unknown component kind {kind!r}; known kinds: {', '.join(KINDS)}")
        provider, _, bare = name.rpartition(":")
        providers = self._by_name.get((kind, bare), [])
        if provider:
            chosen = [p for p in providers if canonical_name(p.provider) == canonical_name(provider)]
            if chosen:
                return chosen[0]
            if providers:
                by = ", ".join(repr(p.qualified_name) for p in providers)
                raise SpecError(f"{kind} {name!r}: {provider!r} provides no {kind} {bare!r}; use one of {by}")
        elif len(providers) == 1:
            return providers[0]
        elif providers:
            listed = " and ".join(f"{p.provider} (plugin {p.plugin!r})" for p in providers)
            spellings = " or ".join(repr(p.qualified_name) for p in providers)
            raise SpecError(f"{kind} {bare!r} is provided by {listed}; name one: {spellings}")
        known = ", ".join(self.names(kind)) or "none"
        hint = ""
        if self.broken:  # the component asked for may be one of theirs: say why they are broken
            reasons = "; ".join(f"{b.plugin}: {_shortened(b.error)}" for b in self.broken[:3])
            more = f"; {len(self.broken) - 3} more" if len(self.broken) > 3 else ""
            hint = f" (broken plugins, whose components are missing: {reasons}{more}; see `regpipe plugins`)"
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
        if len(self._by_name[(kind, component.name)]) > 1:
            label = f"{kind} '{provided.qualified_name}'"
        error = self.check(provided.plugin)
        if error is not None:
            raise PluginError(f"{label} cannot be used: its plugin {provided.plugin!r} is broken ({error})")
        instance, exc = call_plugin(component.factory, **values)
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


def _shortened(text: str, limit: int = 160) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _dist_name(ep: metadata.EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return dist.metadata["Name"] if dist is not None else None


def _dist_version(ep: metadata.EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return dist.version if dist is not None else None


def _own_version() -> str | None:
    try:
        return metadata.version(OWN_DISTRIBUTION)
    except metadata.PackageNotFoundError:  # a source tree that is not installed
        return None


@functools.lru_cache(maxsize=1)
def default_registry() -> Registry:
    """The process-wide registry: the built-ins, then the plugins of installed distributions, on first use."""
    registry = Registry()
    registry.load_entry_points()
    return registry
