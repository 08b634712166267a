"""Where a sweep ran: interpreter, library and plugin versions, CPU; plain data for runs.jsonl.

Versions come from the installed distributions' metadata (importlib.metadata), so
gathering them imports nothing: no slow library is loaded just to be named.
"""

from __future__ import annotations

import os
import platform
import re
from importlib import metadata

import attrs

from regpipe import runtime
from regpipe.registry import ENTRY_POINT_GROUP
from regpipe.result import json_safe

OWN_DISTRIBUTION = "regpipe"
CORE_LIBRARIES = ("numpy", "scipy", "numba")  # what regpipe's own timings depend on
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


@attrs.frozen
class Plugin:
    """An installed plugin distribution and the libraries it wraps (its requirements beyond regpipe's own)."""

    distribution: str
    version: str | None
    libraries: dict[str, str]


@attrs.frozen
class Environment:
    python: str
    platform: str
    cpu: str
    logical_cores: int | None
    regpipe: str | None
    libraries: dict[str, str | None]  # CORE_LIBRARIES -> version (None: not installed)
    plugins: tuple[Plugin, ...]
    # the parallel runtimes' settings the workers started with (regpipe.runtime.in_effect): OMP_WAIT_POLICY,
    # GOMP_SPINCOUNT, KMP_BLOCKTIME, OMP_NUM_THREADS, NUMBA_NUM_THREADS, NUMBA_THREADING_LAYER as set (None: unset),
    # numba_num_threads, numba_threading_layer (None: no parallel region run in this process), set_by_regpipe
    runtime: dict = attrs.field(factory=dict)

    def to_dict(self) -> dict:
        return json_safe(attrs.asdict(self))  # tuples as lists: plain JSON data


def gather() -> Environment:
    return Environment(
        python=platform.python_version(),
        platform=platform.platform(),
        cpu=cpu_model(),
        logical_cores=os.cpu_count(),
        regpipe=_version(OWN_DISTRIBUTION),
        libraries={name: _version(name) for name in CORE_LIBRARIES},
        plugins=plugins(),
        runtime=runtime.in_effect(),
    )


def cpu_model() -> str:
    """The "model name" of /proc/cpuinfo (Linux), else what platform knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as stream:
            for line in stream:
                name, _, value = line.partition(":")
                if name.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def plugins() -> tuple[Plugin, ...]:
    """Every distribution other than regpipe with an entry point in the ``regpipe`` group, loaded or not."""
    names = set()
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(ep, "dist", None)
        if dist is not None and _normal(dist.metadata["Name"]) != OWN_DISTRIBUTION:
            names.add(dist.metadata["Name"])
    ours = set(_requirements(OWN_DISTRIBUTION)) | {OWN_DISTRIBUTION}
    found = []
    for name in sorted(names, key=_normal):
        wrapped = {req: _version(req) for req in _requirements(name) if _normal(req) not in ours}
        found.append(Plugin(name, _version(name), {req: v for req, v in wrapped.items() if v is not None}))
    return tuple(found)


def _requirements(distribution: str) -> list[str]:
    """Names of the distribution's unconditional requirements (extras left out), as it spells them."""
    try:
        declared = metadata.requires(distribution) or []
    except metadata.PackageNotFoundError:
        return []
    names = []
    for text in declared:
        requirement, _, marker = text.partition(";")
        match = _NAME.match(requirement.strip())
        if match and "extra" not in marker:
            names.append(match.group())
    return names


def _normal(name: str) -> str:
    """PEP 503 normal form: kiss_icp, Kiss.ICP and kiss-icp are one distribution."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None
