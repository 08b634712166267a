"""Bench configuration (TOML), validated with errors that name the offending key path.

    [bench]
    trials = 5
    seed = 0
    time_limit_s = 120
    success = { rotation_deg = 1.0, translation_rel = 0.01 }

    [[problems]]
    name = "bunny-15deg"
    type = "synthetic"
    dataset = "stanford-bunny"
    rotation_deg = [10, 20]          # uniform range, or one number
    translation_rel = 0.02

    [[problems]]
    name = "bunny-scans"
    type = "scan-pairs"
    pairs = [["bun045", "bun000"]]

    [pipelines.raw]
    registrar = "icp(max_correspondence_distance=0.01)"

See docs/benchmarks.md for every key.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import attrs

from regpipe.errors import SpecError
from regpipe.pipeline import DEFAULT_INDEX, DEFAULT_REGISTRAR, DEFAULT_SAMPLER
from regpipe.spec import ComponentSpec, parse_spec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_MISSING = object()


class _Table:
    """Reads keys from one TOML table, remembering which were used, so leftovers are errors."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, Mapping):
            raise SpecError(f"{path}: expected a table, got {type(data).__name__}")
        self.data, self.path, self.used = data, path, set()

    def get(self, key: str, kind, default: Any = _MISSING, check=None) -> Any:
        self.used.add(key)
        where = f"{self.path}.{key}" if self.path else key
        if key not in self.data:
            if default is _MISSING:
                raise SpecError(f"{where}: required key is missing")
            return default
        value = self.data[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            raise SpecError(f"{where}: expected {names}, got {value!r}")
        if check is not None:
            problem = check(value)
            if problem:
                raise SpecError(f"{where}: {problem}, got {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            where = f"{self.path}." if self.path else ""
            raise SpecError(f"{where}{unknown[0]}: unknown key; known keys: {', '.join(sorted(self.used))}")


def _positive(value) -> str | None:
    return None if math.isfinite(value) and value > 0 else "must be > 0"


def _fraction(value) -> str | None:
    return None if 0 <= value <= 1 else "must lie in [0, 1]"


def _open_fraction(value) -> str | None:
    return None if 0 < value <= 1 else "must lie in (0, 1]"


# Bounds on what a sweep can sensibly ask for; past them a value is a typo, not an experiment.
MAX_TIME_LIMIT_S = 1e6  # the pool's wait() overflows past ~2.1e6 s; 11.5 days per task is plenty
MAX_TASKS = 1_000_000  # problems x pipelines x trials; the task list is built up front
MAX_OUTLIERS = 0.99  # at most 99 outliers per inlier: n*f/(1-f) points are added
MAX_DIAGONALS = 1e6  # translations and noise, in target diagonals; more only overflows coordinates


def _time_limit(value) -> str | None:
    return _positive(value) or (None if value <= MAX_TIME_LIMIT_S else f"must be at most {MAX_TIME_LIMIT_S:g} s")


def _outliers(value) -> str | None:
    return None if 0 <= value <= MAX_OUTLIERS else f"must lie in [0, {MAX_OUTLIERS:g}]"


def _diagonals(value) -> str | None:
    return None if 0 <= value <= MAX_DIAGONALS else f"must lie in [0, {MAX_DIAGONALS:g}]"


def too_many_tasks(problems: int, pipelines: int, trials: int) -> str | None:
    """Why a sweep of this size is refused, or None (checked before any task list is built)."""
    total = problems * pipelines * trials
    if total <= MAX_TASKS:
        return None
    return (f"{problems} problems x {pipelines} pipelines x {trials} trials = {total} tasks; "
            f"a sweep has at most {MAX_TASKS}")


def _range(table: _Table, key: str, default: float, check) -> tuple[float, float]:
    """A number or a [low, high] pair."""
    value = table.get(key, (int, float, list), default)
    where = f"{table.path}.{key}"
    if isinstance(value, list):
        if len(value) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise SpecError(f"{where}: expected a number or [low, high], got {value!r}")
        low, high = float(value[0]), float(value[1])
    elif isinstance(value, bool):
        raise SpecError(f"{where}: expected a number or [low, high], got {value!r}")
    else:
        low = high = float(value)
    for v in (low, high):
        problem = check(v)
        if problem:
            raise SpecError(f"{where}: {problem}, got {value!r}")
    if low > high:
        raise SpecError(f"{where}: low end {low} is above high end {high}")
    return low, high


@attrs.frozen
class Synthetic:
    """Target = source moved by a random rigid motion about its centroid, then degraded."""

    name: str
    dataset: str
    rotation_deg: tuple[float, float]
    translation_rel: tuple[float, float]
    noise_rel: float = 0.0
    outliers: float = 0.0
    overlap: float = 1.0
    density_gradient: float = 0.0
    base_sampler: str | None = None  # applied once to the dataset (seed 0), e.g. surface sampling of a mesh
    type: str = "synthetic"


@attrs.frozen
class ScanPair:
    """Two real Bunny scans with their bun.conf ground truth; optionally a perturbed start."""

    name: str
    source: str
    target: str
    init_rotation_deg: tuple[float, float] = (0.0, 0.0)
    init_translation_rel: tuple[float, float] = (0.0, 0.0)
    type: str = "scan-pairs"


@attrs.frozen
class PipelineSpec:
    name: str
    sampler: ComponentSpec
    target_sampler: ComponentSpec | None
    index: ComponentSpec
    registrar: ComponentSpec


@attrs.frozen
class BenchConfig:
    problems: tuple[Synthetic | ScanPair, ...]
    pipelines: tuple[PipelineSpec, ...]
    trials: int = 5
    seed: int = 0
    time_limit_s: float = 300.0
    success_rotation_deg: float = 1.0
    success_translation_rel: float = 0.01
    source: str = ""  # the file it came from, for messages

    def problem(self, name: str):
        return next(p for p in self.problems if p.name == name)

    def pipeline(self, name: str) -> PipelineSpec:
        return next(p for p in self.pipelines if p.name == name)


def _name(value: str) -> str | None:
    return None if value and all(c.isalnum() or c in "-_./" for c in value) else "use letters, digits and - _ . /"


def _base_sampler(table: _Table) -> str | None:
    value = table.get("base_sampler", (str, Mapping), None)
    return None if value is None else str(parse_spec(value, where=f"{table.path}.base_sampler"))


def _problems(raw: Any) -> list:
    if not isinstance(raw, list) or not raw:
        raise SpecError("problems: expected a non-empty array of tables ([[problems]])")
    problems = []
    for i, entry in enumerate(raw):
        table = _Table(entry, f"problems[{i}]")
        name = table.get("name", str, check=_name)
        kind = table.get("type", str, "synthetic", check=lambda v: None if v in ("synthetic", "scan-pairs")
                         else "must be 'synthetic' or 'scan-pairs'")
        if kind == "synthetic":
            problems.append(Synthetic(
                name=name,
                dataset=table.get("dataset", str),
                rotation_deg=_range(table, "rotation_deg", 15.0, lambda v: None if 0 <= v <= 180 else "must lie in [0, 180]"),
                translation_rel=_range(table, "translation_rel", 0.02, _diagonals),
                noise_rel=table.get("noise_rel", float, 0.0, _diagonals),
                outliers=table.get("outliers", float, 0.0, _outliers),
                overlap=table.get("overlap", float, 1.0, _open_fraction),
                density_gradient=table.get("density_gradient", float, 0.0,
                                           lambda v: None if 0 <= v < 1 else "must lie in [0, 1)"),
                base_sampler=_base_sampler(table),
            ))
        else:
            pairs = table.get("pairs", list)
            rotation = _range(table, "init_rotation_deg", 0.0, lambda v: None if 0 <= v <= 180 else "must lie in [0, 180]")
            translation = _range(table, "init_translation_rel", 0.0, _diagonals)
            from regpipe.datasets.bunny_scans import SCANS

            for j, pair in enumerate(pairs):
                where = f"problems[{i}].pairs[{j}]"
                if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(s, str) for s in pair)):
                    raise SpecError(f"{where}: expected [source_scan, target_scan], got {pair!r}")
                for scan in pair:
                    if scan not in SCANS:
                        raise SpecError(f"{where}: unknown bunny scan {scan!r}; known: {', '.join(SCANS)}")
                problems.append(ScanPair(f"{name}/{pair[0]}-{pair[1]}", pair[0], pair[1], rotation, translation))
        table.finish()
    names = [p.name for p in problems]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate:
        raise SpecError(f"problems: name {duplicate!r} is used twice")
    return problems


def _pipelines(raw: Any) -> list[PipelineSpec]:
    if not isinstance(raw, Mapping) or not raw:
        raise SpecError("pipelines: expected a table of named pipelines ([pipelines.NAME])")
    pipelines = []
    for name, entry in raw.items():
        where = f"pipelines.{name}"
        problem = _name(name)
        if problem:
            raise SpecError(f"{where}: bad pipeline name ({problem})")
        table = _Table(entry, where)

        def spec(key, default):
            value = table.get(key, (str, Mapping), default)
            return None if value is None else parse_spec(value, where=f"{where}.{key}")

        pipelines.append(PipelineSpec(
            name, spec("sampler", DEFAULT_SAMPLER), spec("target_sampler", None), spec("index", DEFAULT_INDEX),
            spec("registrar", DEFAULT_REGISTRAR),
        ))
        table.finish()
    return pipelines


def parse_config(data: Mapping[str, Any], source: str = "") -> BenchConfig:
    top = _Table(data, "")
    bench = _Table(top.get("bench", Mapping, {}), "bench")
    success = _Table(bench.get("success", Mapping, {}), "bench.success")
    config = BenchConfig(
        problems=tuple(_problems(top.get("problems", list))),
        pipelines=tuple(_pipelines(top.get("pipelines", Mapping))),
        trials=bench.get("trials", int, 5, lambda v: None if v >= 1 else "must be >= 1"),
        seed=bench.get("seed", int, 0, lambda v: None if v >= 0 else "must be >= 0"),
        time_limit_s=bench.get("time_limit_s", float, 300.0, _time_limit),
        success_rotation_deg=success.get("rotation_deg", float, 1.0, _positive),
        success_translation_rel=success.get("translation_rel", float, 0.01, _positive),
        source=source,
    )
    for table in (success, bench, top):
        table.finish()
    problem = too_many_tasks(len(config.problems), len(config.pipelines), config.trials)
    if problem:
        raise SpecError(f"bench.trials: {problem}")
    return config


def load_config(path: str | Path) -> BenchConfig:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: skip a byte-order mark
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read config ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML ({exc})") from None
    try:
        return parse_config(data, str(path))
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None


def check_components(config: BenchConfig, registry=None) -> None:
    """Build every pipeline's components once, so a misspelt name fails before the sweep starts."""
    from regpipe.registry import default_registry

    registry = registry or default_registry()
    for i, problem in enumerate(config.problems):
        if getattr(problem, "base_sampler", None) is not None:
            try:
                registry.create("sampler", problem.base_sampler, where=f"problems[{i}].base_sampler")
            except SpecError as exc:
                raise SpecError(f"{config.source}: {exc}" if config.source else str(exc)) from None
    for pipeline in config.pipelines:
        for kind, key in (("sampler", "sampler"), ("sampler", "target_sampler"), ("index", "index"),
                          ("registrar", "registrar")):
            spec = getattr(pipeline, key)
            if spec is not None:
                try:
                    registry.create(kind, spec, where=f"pipelines.{pipeline.name}.{key}")
                except SpecError as exc:
                    raise SpecError(f"{config.source}: {exc}" if config.source else str(exc)) from None
