"""Bench configuration (TOML) as frozen attrs classes, read by one loader whose errors name the key path.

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
    pairs = [["bun045", "bun000"]]   # or "overlap>=0.3": every pair overlapping that much
    initial_rotation_deg = [0, 180]  # turn the source about its centroid per trial (any problem type)

    [pipelines.raw]
    registrar = "icp(max_correspondence_distance=0.01)"

    [[problems]]
    name = "kitchen"
    type = "3dmatch"                 # also "pair", "kitti", "eth": real data (below)
    path = "dataset:3dmatch/7-scenes-redkitchen"
    overlap = [0.3, 1.0]

Each table maps onto one class whose fields are its keys: ``[bench]`` onto BenchSettings (its ``success`` onto
Success), each ``[[problems]]`` table onto Synthetic, ScanPairs, Pair, ThreeDMatch, Kitti or Eth (by its
``type``), each ``[pipelines.NAME]`` onto PipelineSpec.  A field (made by :func:`key`) holds the key's default,
written only there, how a TOML value is read (its type) and what it must then be (its range); :func:`from_table`
reads a table onto its class, and the same checks refuse a bad value made in code.

Words: a *problem spec* (Synthetic, a ScanPair: one per pair of a ScanPairs table, or a FilePair: one per pair
of a real-data table) is what the config says a problem is; bench/problems.py makes a Problem (the clouds, the
ground truth, the start) from one for each trial.  Paths are relative to the config file's folder (a spec keeps
them as written, and that folder beside them), or ``dataset:NAME/...`` (regpipe.datasets.resolve).  The real-data
tables read their files when the config is loaded: a missing file, a gt.log that cannot be read or a filter that
leaves no pair is a SpecError naming the key, before any task starts.  See docs/benchmarks.md for every key.
"""

from __future__ import annotations

import contextvars
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Union

import attrs
import numpy as np

from regpipe.errors import DatasetError, InputError, SpecError
from regpipe.kit.validators import is_finite_positive
from regpipe.metrics import SUCCESS_ROTATION_DEG, SUCCESS_TRANSLATION_REL, RecallCriterion
from regpipe.pipeline import DEFAULT_INDEX, DEFAULT_REGISTRAR, DEFAULT_SAMPLER
from regpipe.spec import ComponentSpec, parse_spec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: What is wrong with a value, in the words of an error message ("must be > 0"), or None when nothing is.
Check = Callable[[Any], Union[str, None]]
#: How a TOML value becomes a field's value: ``read(value, where)``; a SpecError naming ``where`` if it cannot.
Reader = Callable[[Any, str], Any]


# --------------------------------------------------------------------------- the loader

@attrs.frozen
class _Checked:
    """An attrs validator made of a Check: a value given in code is refused as one from a file is."""

    check: Check

    def __call__(self, instance, attribute, value) -> None:
        reason = self.check(value)
        if reason:
            raise SpecError(f"{attribute.name}: {reason}, got {value!r}")


def key(default: Any = attrs.NOTHING, check: Check | None = None, *, read: Reader, converter=None):
    """A field that is a TOML key: its default (none: the key is required), its reader and its check."""
    return attrs.field(default=default, converter=converter, validator=None if check is None else _Checked(check),
                       metadata={"read": read, "check": check})


def from_table(cls: type, data: Any, where: str, **given: Any):
    """An instance of ``cls`` from the TOML table ``data`` at key path ``where``.

    Its keys are the fields made by :func:`key`, read in field order, so the first bad key is the one named;
    ``given`` fills the others (a pipeline's name is its table's).  An unknown key is refused with the known ones.
    """
    if not isinstance(data, Mapping):
        raise SpecError(f"{where or 'config'}: expected a table, got {data!r}")
    keys = [field for field in attrs.fields(cls) if "read" in field.metadata]
    values = {}
    for field in keys:
        path = f"{where}.{field.name}" if where else field.name
        if field.name not in data:
            if field.default is attrs.NOTHING:
                raise SpecError(f"{path}: required key is missing")
            continue
        raw = data[field.name]
        value = field.metadata["read"](raw, path)
        check = field.metadata["check"]
        reason = check and check(value)
        if reason:
            raise SpecError(f"{path}: {reason}, got {raw!r}")
        values[field.name] = value
    unknown = sorted(set(data) - {field.name for field in keys})
    if unknown:
        path = f"{where}.{unknown[0]}" if where else unknown[0]
        raise SpecError(f"{path}: unknown key; known keys: {', '.join(sorted(field.name for field in keys))}")
    return cls(**values, **given)


def _typed(kind: type, words: str) -> Reader:
    def read(value: Any, where: str) -> Any:
        if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
            raise SpecError(f"{where}: expected {words}, got {value!r}")
        return value

    return read


read_int = _typed(int, "int")
read_str = _typed(str, "str")
_read_float = _typed(float, "float")


def read_float(value: Any, where: str) -> float:
    if isinstance(value, int) and not isinstance(value, bool):  # TOML's 300 for 300.0
        value = float(value)
    return _read_float(value, where)


def _is_int_or_float(value: Any) -> bool:
    """A TOML number: an int or a float (nan and inf included), not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_range(value: Any, where: str) -> tuple[float, float]:
    """A number (low = high) or [low, high]: a uniform range."""
    if _is_int_or_float(value):
        return (float(value), float(value))
    if isinstance(value, list) and len(value) == 2 and all(map(_is_int_or_float, value)):
        low, high = float(value[0]), float(value[1])
        if low > high:
            raise SpecError(f"{where}: low end {low} is above high end {high}")
        return (low, high)
    raise SpecError(f"{where}: expected a number or [low, high], got {value!r}")


def _pair(value: Any) -> Any:
    """A range as a tuple (a payload's JSON gives a list); anything else is left to the check."""
    return tuple(value) if isinstance(value, list) else value


def read_spec(value: Any, where: str) -> ComponentSpec:
    """A component spec: "NAME(key=value)" or a table with a name."""
    if not isinstance(value, (str, Mapping)):
        raise SpecError(f"{where}: expected str or table, got {value!r}")
    return parse_spec(value, where=where)


def table_of(cls: type) -> Reader:
    return lambda value, where: from_table(cls, value, where)


# --------------------------------------------------------------------------- checks

# Bounds on what a sweep can sensibly ask for; past them a value is a typo, not an experiment.
MAX_TIME_LIMIT_S = 1e6  # the pool's wait() overflows past ~2.1e6 s; 11.5 days per task is plenty
MAX_TASKS = 1_000_000  # problems x pipelines x trials; the task list is built up front
MAX_OUTLIERS = 0.99  # at most 99 outliers per inlier: n*f/(1-f) points are added
MAX_DIAGONALS = 1e6  # translations and noise, in target diagonals; more only overflows coordinates


def _positive(value) -> str | None:
    return None if is_finite_positive(value) else "must be > 0"


def _at_least(low: int) -> Check:
    return lambda value: None if value >= low else f"must be >= {low}"


def _within(low: float, high: float, *, open_low: bool = False, open_high: bool = False) -> Check:
    words = f"must lie in {'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"

    def check(value) -> str | None:
        above = value > low if open_low else value >= low
        below = value < high if open_high else value <= high
        return None if above and below else words  # NaN is neither

    return check


def _ends(check: Check) -> Check:
    """A range's check: each end passes ``check``, and (for a range made in code) low <= high."""
    def ends(pair) -> str | None:
        low, high = pair
        return check(low) or check(high) or (f"low end {low} is above high end {high}" if low > high else None)

    return ends


def _time_limit(value) -> str | None:
    """Also the check of `regpipe bench --time-limit`."""
    return _positive(value) or (None if value <= MAX_TIME_LIMIT_S else f"must be at most {MAX_TIME_LIMIT_S:g} s")


#: Longest problem or pipeline name: names head tables and name the report's files.
MAX_NAME_LENGTH = 100


def _name(value: str) -> str | None:
    if len(value) > MAX_NAME_LENGTH:
        return f"at most {MAX_NAME_LENGTH} characters (this one has {len(value)})"
    return None if value and all(c.isalnum() or c in "-_./" for c in value) else "use letters, digits and - _ . /"


def _is(tag: str) -> Check:
    return lambda value: None if value == tag else f"must be {tag!r}"


_TRIALS, _SEED = _at_least(1), _at_least(0)
_ANGLE = _within(0, 180)
_DIAGONALS = _within(0, MAX_DIAGONALS)


def too_many_tasks(problems: int, pipelines: int, trials: int) -> str | None:
    """Why a sweep of this size is refused, or None (checked before any task list is built)."""
    total = problems * pipelines * trials
    if total <= MAX_TASKS:
        return None
    return (f"{problems} problems x {pipelines} pipelines x {trials} trials = {total} tasks; "
            f"a sweep has at most {MAX_TASKS}")


# --------------------------------------------------------------------------- the tables

@attrs.frozen(kw_only=True)
class Success:
    """``bench.success``: a task succeeds when both errors of its final estimate are below these."""

    rotation_deg: float = key(SUCCESS_ROTATION_DEG, _positive, read=read_float)  # defaults: regpipe.metrics
    translation_rel: float = key(SUCCESS_TRANSLATION_REL, _positive, read=read_float)


@attrs.frozen(kw_only=True)
class BenchSettings:
    """``[bench]``: how a sweep runs."""

    trials: int = key(5, _TRIALS, read=read_int)
    seed: int = key(0, _SEED, read=read_int)
    time_limit_s: float = key(300.0, _time_limit, read=read_float)
    success: Success = key(Success(), read=table_of(Success))


def _read_sampler_text(value: Any, where: str) -> str:
    return str(read_spec(value, where))  # as text: part of the task's payload and fingerprint


@attrs.frozen(kw_only=True)
class Synthetic:
    """A problem spec and its ``[[problems]]`` table: the target is the source moved by a random rigid motion
    about its centroid, then degraded (bench/problems.py)."""

    name: str = key(check=_name, read=read_str)
    type: str = key("synthetic", _is("synthetic"), read=read_str)
    dataset: str = key(read=read_str)
    rotation_deg: tuple[float, float] = key((15.0, 15.0), _ends(_ANGLE), read=read_range, converter=_pair)
    translation_rel: tuple[float, float] = key((0.02, 0.02), _ends(_DIAGONALS), read=read_range, converter=_pair)
    noise_rel: float = key(0.0, _DIAGONALS, read=read_float)
    outliers: float = key(0.0, _within(0, MAX_OUTLIERS), read=read_float)
    overlap: float = key(1.0, _within(0, 1, open_low=True), read=read_float)
    density_gradient: float = key(0.0, _within(0, 1, open_high=True), read=read_float)
    # applied once to the dataset (seed 0), e.g. surface sampling of a mesh
    base_sampler: str | None = key(None, read=_read_sampler_text)
    initial_rotation_deg: tuple[float, float] = key((0.0, 0.0), _ends(_ANGLE), read=read_range, converter=_pair)
    folder: str = attrs.field(default="", eq=False)  # the config's folder, where a relative dataset path starts

    def specs(self, where: str = "") -> tuple[Synthetic, ...]:
        return (self,)


@attrs.frozen(kw_only=True)
class ScanPair:
    """A problem spec: two real Bunny scans with their bun.conf ground truth; optionally a perturbed start."""

    name: str
    source: str
    target: str
    init_rotation_deg: tuple[float, float] = attrs.field(converter=_pair)
    init_translation_rel: tuple[float, float] = attrs.field(converter=_pair)
    type: str = attrs.field(default="scan-pairs", validator=_Checked(_is("scan-pairs")))
    initial_rotation_deg: tuple[float, float] = attrs.field(default=(0.0, 0.0), converter=_pair,
                                                            validator=_Checked(_ends(_ANGLE)))


OVERLAP_PAIRS = "overlap>="  # pairs = "overlap>=0.3": every pair of scans overlapping by at least that much


def _read_pairs(value: Any, where: str) -> tuple[tuple[str, str], ...]:
    """``[[source, target], ...]``, or ``"overlap>=X"``: the scan pairs whose overlap is at least X (X in [0, 1])."""
    from regpipe.datasets.bunny_scans import SCANS, pairs_by_overlap

    if isinstance(value, str):
        text = value.replace(" ", "")
        try:
            minimum = float(text[len(OVERLAP_PAIRS):]) if text.startswith(OVERLAP_PAIRS) else math.nan
        except ValueError:
            minimum = math.nan
        if not 0.0 <= minimum <= 1.0:
            raise SpecError(f"{where}: expected [[source_scan, target_scan], ...] or \"overlap>=X\" with X in "
                            f"[0, 1], got {value!r}")
        pairs = tuple(pairs_by_overlap(minimum))
        if not pairs:
            raise SpecError(f"{where}: no pair of scans overlaps by at least {minimum:g}")
        return pairs
    if not isinstance(value, list):
        raise SpecError(f"{where}: expected list or \"overlap>=X\", got {value!r}")
    for j, pair in enumerate(value):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(s, str) for s in pair)):
            raise SpecError(f"{where}[{j}]: expected [source_scan, target_scan], got {pair!r}")
        for scan in pair:
            if scan not in SCANS:
                raise SpecError(f"{where}[{j}]: unknown bunny scan {scan!r}; known: {', '.join(SCANS)}")
    return tuple(tuple(pair) for pair in value)


@attrs.frozen(kw_only=True)
class ScanPairs:
    """A ``[[problems]]`` table of type scan-pairs: one ScanPair per pair, named NAME/SOURCE-TARGET."""

    name: str = key(check=_name, read=read_str)
    type: str = key("scan-pairs", _is("scan-pairs"), read=read_str)
    pairs: tuple[tuple[str, str], ...] = key(read=_read_pairs)
    init_rotation_deg: tuple[float, float] = key((0.0, 0.0), _ends(_ANGLE), read=read_range, converter=_pair)
    init_translation_rel: tuple[float, float] = key((0.0, 0.0), _ends(_DIAGONALS), read=read_range,
                                                    converter=_pair)
    initial_rotation_deg: tuple[float, float] = key((0.0, 0.0), _ends(_ANGLE), read=read_range, converter=_pair)

    def specs(self, where: str = "") -> tuple[ScanPair, ...]:
        return tuple(ScanPair(name=f"{self.name}/{source}-{target}", source=source, target=target,
                              init_rotation_deg=self.init_rotation_deg, init_translation_rel=self.init_translation_rel,
                              initial_rotation_deg=self.initial_rotation_deg)
                     for source, target in self.pairs)


# --------------------------------------------------------------------------- real data: paths

#: The folder relative paths start at while a config is parsed (parse_config sets it: the config file's folder).
_FOLDER: contextvars.ContextVar[str] = contextvars.ContextVar("regpipe_config_folder", default="")
DATASET_PREFIX = "dataset:"  # a path inside a registered dataset: dataset:NAME/RELATIVE/PATH


def resolve_path(written: str, folder: str | Path = "", where: str = "", kind: str | None = None) -> Path:
    """Where a path written in a config points: ``dataset:NAME/...`` inside a registered dataset, an absolute path,
    or one relative to ``folder`` (the config's; "" the current folder).  ``kind`` "file" or "folder": it must be
    one, or a SpecError naming ``where`` says what is missing."""
    if written.startswith(DATASET_PREFIX):
        from regpipe import datasets

        try:
            path = datasets.resolve(written[len(DATASET_PREFIX):])
        except DatasetError as exc:
            raise SpecError(f"{where}: {exc}") from None
    else:
        path = Path(written).expanduser()
        if not path.is_absolute() and folder:
            path = Path(folder) / path
    if kind == "file" and not path.is_file():
        raise SpecError(f"{where}: no such file {path}" + _relative_to(written, folder))
    if kind == "folder" and not path.is_dir():
        raise SpecError(f"{where}: no such folder {path}" + _relative_to(written, folder))
    return path


def _relative_to(written: str, folder: str | Path) -> str:
    if written.startswith(DATASET_PREFIX) or Path(written).expanduser().is_absolute():
        return ""
    if not folder:
        return " (relative to the current folder)"
    return f" (relative paths start at the config's folder, {folder})"


def _inside(base: str, written: str) -> str:
    """A path written relative to a dataset folder's ``base`` (as written), as written relative to the config."""
    if written.startswith(DATASET_PREFIX) or Path(written).expanduser().is_absolute():
        return written
    return f"{base.rstrip('/')}/{written}"


# --------------------------------------------------------------------------- real data: the problem spec

Matrix = tuple[tuple[float, ...], ...]
FILE_TYPES = ("pair", "3dmatch", "kitti", "eth")


def _matrix(value) -> Matrix | None:
    """A matrix as a tuple of rows (a payload's JSON gives lists, code may give an array); None stays None."""
    return None if value is None else tuple(tuple(float(x) for x in row) for row in np.asarray(value).tolist())


def _criterion(value) -> RecallCriterion | None:
    return RecallCriterion(**value) if isinstance(value, Mapping) else value


@attrs.frozen(kw_only=True)
class FilePair:
    """A problem spec of real data: two cloud files and, when known, the pose between them.

    A ``pair``, ``3dmatch``, ``kitti`` or ``eth`` table makes one per pair, everything read and checked when the
    config is loaded: the files' paths as written (relative to ``folder``, the config's, or ``dataset:...``), the
    ground truth ``truth`` (maps source points into the target's frame), the start ``initial`` (None: the
    identity), the 6 x 6 ``information`` matrix (3DMatch gt.info) and the benchmark's ``recall`` criterion.
    Published matrices arrive projected onto SO(3) when they were orthonormal only within 1e-3 (``notes`` says so).
    """

    name: str = attrs.field(validator=_Checked(_name))
    type: str = attrs.field(validator=_Checked(lambda v: None if v in FILE_TYPES else f"must be one of {FILE_TYPES}"))
    source: str
    target: str
    truth: Matrix | None = attrs.field(default=None, converter=_matrix)
    initial: Matrix | None = attrs.field(default=None, converter=_matrix)
    information: Matrix | None = attrs.field(default=None, converter=_matrix)
    recall: RecallCriterion | None = attrs.field(default=None, converter=_criterion)
    initial_rotation_deg: tuple[float, float] = attrs.field(default=(0.0, 0.0), converter=_pair,
                                                            validator=_Checked(_ends(_ANGLE)))
    # not what the problem is, so neither compared nor fingerprinted: where relative paths start, the overlap
    # measured while loading (a filter needed it), what loading noticed
    folder: str = attrs.field(default="", eq=False)
    overlap: float | None = attrs.field(default=None, eq=False)
    notes: str = attrs.field(default="", eq=False)


# --------------------------------------------------------------------------- real data: the tables


def _optional(check: Check) -> Check:
    return lambda value: None if value is None else check(value)


@attrs.frozen(kw_only=True)
class Recall:
    """``recall = {rotation_deg, translation, rmse}``: the registration-recall criterion, in the data's units; a key
    not given is the benchmark's default (docs/benchmarks.md).  ``rmse``: the 3DMatch correspondence RMSE bound."""

    rotation_deg: float | None = key(None, _optional(_positive), read=read_float)
    translation: float | None = key(None, _optional(_positive), read=read_float)
    rmse: float | None = key(None, _optional(_positive), read=read_float)

    def criterion(self, default: RecallCriterion | None, where: str) -> RecallCriterion | None:
        """This table over ``default`` (a benchmark's thresholds, None for a pair): the criterion, or None."""
        if default is None and self == Recall():
            return None
        rotation = self.rotation_deg if self.rotation_deg is not None else getattr(default, "rotation_deg", None)
        translation = self.translation if self.translation is not None else getattr(default, "translation", None)
        rmse = self.rmse if self.rmse is not None else getattr(default, "rmse", None)
        if rotation is None or translation is None:
            raise SpecError(f"{where}.recall: give rotation_deg and translation both (this type has no benchmark "
                            "default)")
        return RecallCriterion(rotation, translation, rmse)


#: Each benchmark's published registration-recall thresholds (docs/benchmarks.md says where each comes from).
RECALL_3DMATCH = RecallCriterion(15.0, 0.3, 0.2)  # DGR: 15 deg, 30 cm; 3DMatch (and Predator): RMSE < 0.2 m (gt.info)
RECALL_KITTI = RecallCriterion(5.0, 0.6)  # DGR / Predator; 3DFeatNet and FCGF used 5 deg, 2 m
RECALL_ETH = RecallCriterion(2.0, 0.3)  # BUFFER's evaluation on ETH (BUFFER-X's ETH/test.py): 2 deg, 30 cm


def _read_pair_files(value: Any, where: str) -> tuple[PairFiles, ...]:
    if not isinstance(value, list) or not value:
        raise SpecError(f"{where}: expected a non-empty list of tables {{source = ..., target = ...}}, got {value!r}")
    return tuple(from_table(PairFiles, entry, f"{where}[{j}]") for j, entry in enumerate(value))


def _read_overlap(value: Any, where: str) -> tuple[float, float]:
    """``overlap = X`` (at least X) or ``[low, high]``, each in [0, 1]."""
    low, high = (float(value), 1.0) if _is_int_or_float(value) else read_range(value, where)
    return (low, high)


def _read_frame_pairs(value: Any, where: str) -> tuple[tuple[int, int], ...]:
    if not isinstance(value, list):
        raise SpecError(f"{where}: expected [[first_frame, second_frame], ...], got {value!r}")
    for j, pair in enumerate(value):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(f, int) and not isinstance(f, bool)
                                                                   and f >= 0 for f in pair)):
            raise SpecError(f"{where}[{j}]: expected [first_frame, second_frame] (frame numbers), got {pair!r}")
    return tuple(tuple(pair) for pair in value)


def _published(path: Path, where: str) -> tuple[Any, str]:
    """A 4 x 4 text file as published (regpipe.transform.read_published): its transform and note ("" if none)."""
    from regpipe.transform import read_published

    try:
        transform, note = read_published(path)
    except InputError as exc:
        raise SpecError(f"{where}: {exc}") from None
    return transform, note or ""


def _published_matrix(matrix, where: str):
    """A matrix a benchmark's file holds, as a RigidTransform (projected onto SO(3) within 1e-3), and its deviation."""
    from regpipe.transform import RigidTransform

    try:
        return RigidTransform.from_published(matrix)
    except InputError as exc:
        raise SpecError(f"{where}: {exc}") from None


def _note(where: str, deviation: float) -> str:
    from regpipe.transform import projection_note

    return projection_note(where, deviation) or ""


@attrs.frozen(kw_only=True)
class PairFiles:
    """One of a pair table's ``pairs = [{source = ..., target = ...}, ...]``: named ``name`` or by its index."""

    name: str | None = key(None, _optional(_name), read=read_str)
    source: str = key(read=read_str)
    target: str = key(read=read_str)
    ground_truth: str | None = key(None, read=read_str)
    initial: str | None = key(None, read=read_str)


@attrs.frozen(kw_only=True)
class Pair:
    """A ``[[problems]]`` table of type pair: the user's own files (``source``, ``target``, optional 4 x 4 text
    ``ground_truth`` and ``initial``), or many pairs (``pairs``) named NAME/INDEX or NAME/THEIR-NAME."""

    name: str = key(check=_name, read=read_str)
    type: str = key("pair", _is("pair"), read=read_str)
    source: str | None = key(None, read=read_str)
    target: str | None = key(None, read=read_str)
    ground_truth: str | None = key(None, read=read_str)
    initial: str | None = key(None, read=read_str)
    pairs: tuple[PairFiles, ...] = key((), read=_read_pair_files)
    initial_rotation_deg: tuple[float, float] = key((0.0, 0.0), _ends(_ANGLE), read=read_range, converter=_pair)
    recall: Recall = key(Recall(), read=table_of(Recall))
    folder: str = attrs.field(default="", eq=False)

    def specs(self, where: str = "") -> tuple[FilePair, ...]:
        single = (self.source, self.target, self.ground_truth, self.initial)
        if self.pairs and any(value is not None for value in single):
            raise SpecError(f"{where}: give source and target (one pair) or pairs = [...], not both")
        if not self.pairs:
            for key_name in ("source", "target"):
                if getattr(self, key_name) is None:
                    raise SpecError(f"{where}.{key_name}: required key is missing (or give pairs = [...])")
            entries = [(self.name, where, PairFiles(source=self.source, target=self.target,
                                                    ground_truth=self.ground_truth, initial=self.initial))]
        else:
            entries = [(f"{self.name}/{entry.name or j}", f"{where}.pairs[{j}]", entry)
                       for j, entry in enumerate(self.pairs)]
        recall = self.recall.criterion(None, where)
        specs = []
        for name, at, entry in entries:
            for key_name in ("source", "target"):
                resolve_path(getattr(entry, key_name), self.folder, f"{at}.{key_name}", "file")
            truth = initial = None
            notes = []
            for key_name in ("ground_truth", "initial"):
                written = getattr(entry, key_name)
                if written is not None:
                    transform, note = _published(resolve_path(written, self.folder, f"{at}.{key_name}", "file"),
                                                 f"{at}.{key_name}")
                    truth, initial = (transform, initial) if key_name == "ground_truth" else (truth, transform)
                    notes.append(note)
            specs.append(FilePair(
                name=name, type="pair", source=entry.source, target=entry.target,
                truth=None if truth is None else truth.matrix, initial=None if initial is None else initial.matrix,
                recall=recall, initial_rotation_deg=self.initial_rotation_deg, folder=self.folder,
                notes="; ".join(n for n in notes if n)))
        return tuple(specs)


def _overlaps_cache() -> Path:
    from regpipe import datasets

    return datasets.cache_dir() / "overlaps"


@attrs.frozen(kw_only=True)
class ThreeDMatch:
    """A ``[[problems]]`` table of type 3dmatch: a scene folder's pairs, from its gt.log.

    gt.log's record ``i j n`` holds the pose that maps fragment j into fragment i's frame: the source is
    cloud_bin_j.ply, the target cloud_bin_i.ply, the truth that pose (as published, projected onto SO(3)), the
    problem named NAME/i-j.  ``overlap`` keeps the pairs whose overlap under the truth lies in [low, high].
    """

    name: str = key(check=_name, read=read_str)
    type: str = key("3dmatch", _is("3dmatch"), read=read_str)
    path: str = key(read=read_str)  # the scene folder
    gt_log: str = key("gt.log", read=read_str)  # relative to path
    gt_info: str | None = key(None, read=read_str)  # default: path/gt.info where there is one
    overlap: tuple[float, float] | None = key(None, _optional(_ends(_within(0, 1))), read=_read_overlap,
                                              converter=attrs.converters.optional(_pair))
    initial_rotation_deg: tuple[float, float] = key((0.0, 0.0), _ends(_ANGLE), read=read_range, converter=_pair)
    recall: Recall = key(Recall(), read=table_of(Recall))
    folder: str = attrs.field(default="", eq=False)

    def specs(self, where: str = "") -> tuple[FilePair, ...]:
        from regpipe.datasets import layouts

        scene = resolve_path(self.path, self.folder, f"{where}.path", "folder")
        log = resolve_path(_inside(self.path, self.gt_log), self.folder, f"{where}.gt_log", "file")
        try:
            records = layouts.read_log(log)
        except InputError as exc:
            raise SpecError(f"{where}.gt_log: {exc}") from None
        information: dict = {}
        if self.gt_info is not None or (scene / "gt.info").is_file():
            info = resolve_path(_inside(self.path, self.gt_info or "gt.info"), self.folder, f"{where}.gt_info", "file")
            try:
                information = layouts.read_info(info)
            except InputError as exc:
                raise SpecError(f"{where}.gt_info: {exc}") from None
        recall = self.recall.criterion(RECALL_3DMATCH, where)
        specs, overlaps = [], []
        for record in records:
            source, target = (_inside(self.path, layouts.FRAGMENT.format(n)) for n in (record.j, record.i))
            for written, n in ((source, record.j), (target, record.i)):
                if not resolve_path(written, self.folder).is_file():
                    raise SpecError(f"{where}.path: {scene} has no {layouts.FRAGMENT.format(n)} ({log}:{record.line} "
                                    f"pairs fragments {record.i} and {record.j})")
            truth, deviation = _published_matrix(record.matrix, f"{where}.gt_log: {log}:{record.line}")
            overlap = None
            if self.overlap is not None:
                overlap = layouts.scan_overlap(resolve_path(source, self.folder), resolve_path(target, self.folder),
                                               truth, cache=_overlaps_cache())
                overlaps.append(overlap)
                if not self.overlap[0] <= overlap <= self.overlap[1]:
                    continue
            specs.append(FilePair(
                name=f"{self.name}/{record.i}-{record.j}", type="3dmatch", source=source, target=target,
                truth=truth.matrix, information=information.get((record.i, record.j)), recall=recall,
                initial_rotation_deg=self.initial_rotation_deg, folder=self.folder, overlap=overlap,
                notes=_note(f"{log}:{record.line}", deviation)))
        if not specs:
            low, high = self.overlap
            raise SpecError(f"{where}.overlap: no pair of {log} overlaps by [{low:g}, {high:g}] (its {len(overlaps)} "
                            f"pairs overlap by {min(overlaps):.3g} to {max(overlaps):.3g})")
        return tuple(specs)


@attrs.frozen(kw_only=True)
class Kitti:
    """A ``[[problems]]`` table of type kitti: an odometry sequence folder's frame pairs.

    Pairs by FCGF's rule (layouts.fcgf_pairs, ``min_distance_m``), or every ``stride`` frames; the source is the
    earlier frame, the target the later, the truth ``inv(T_j) T_i`` of their LiDAR poses
    ``T = inv(Tr) T_cam Tr`` (poses.txt in the left camera's frame, Tr from calib.txt); named NAME/I-J.
    """

    name: str = key(check=_name, read=read_str)
    type: str = key("kitti", _is("kitti"), read=read_str)
    path: str = key(read=read_str)  # the sequence folder (sequences/NN)
    poses: str | None = key(None, read=read_str)  # default: path/poses.txt, else path/../../poses/NN.txt
    calib: str = key("calib.txt", read=read_str)  # relative to path
    min_distance_m: float = key(10.0, _positive, read=read_float)
    stride: int | None = key(None, _optional(_at_least(1)), read=read_int)
    exclude: tuple[tuple[int, int], ...] = key((), read=_read_frame_pairs)
    initial_rotation_deg: tuple[float, float] = key((0.0, 0.0), _ends(_ANGLE), read=read_range, converter=_pair)
    recall: Recall = key(Recall(), read=table_of(Recall))
    folder: str = attrs.field(default="", eq=False)

    def specs(self, where: str = "") -> tuple[FilePair, ...]:
        from regpipe.datasets import layouts

        sequence = resolve_path(self.path, self.folder, f"{where}.path", "folder")
        velodyne = resolve_path(_inside(self.path, "velodyne"), self.folder, f"{where}.path", "folder")
        if self.poses is not None:
            poses_file = resolve_path(_inside(self.path, self.poses), self.folder, f"{where}.poses", "file")
        else:
            candidates = [sequence / "poses.txt", sequence.parent.parent / "poses" / f"{sequence.name}.txt"]
            poses_file = next((c for c in candidates if c.is_file()), None)
            if poses_file is None:
                raise SpecError(f"{where}.poses: no poses file: neither {candidates[0]} nor {candidates[1]} "
                                "(KITTI publishes ground truth for sequences 00-10); give poses = FILE")
        calib_file = resolve_path(_inside(self.path, self.calib), self.folder, f"{where}.calib", "file")
        try:
            camera, tr = layouts.read_kitti_poses(poses_file), layouts.read_kitti_calib(calib_file)
        except InputError as exc:
            raise SpecError(f"{where}: {exc}") from None
        frames = layouts.kitti_frames(velodyne)
        if not frames:
            raise SpecError(f"{where}.path: {velodyne} holds no NNNNNN.bin frames")
        if frames[-1] >= len(camera):
            raise SpecError(f"{where}.poses: {poses_file} has {len(camera)} poses, but {velodyne} has frame "
                            f"{frames[-1]}")
        if self.stride is not None:
            pairs = layouts.stride_pairs(frames, self.stride)
        else:
            pairs = layouts.fcgf_pairs(camera[:, :3, 3], frames, self.min_distance_m)
        pairs = [pair for pair in pairs if pair not in set(self.exclude)]
        if not pairs:
            rule = f"stride {self.stride}" if self.stride is not None else f"min_distance_m {self.min_distance_m:g}"
            raise SpecError(f"{where}: no frame pair of {velodyne} ({len(frames)} frames) by {rule}")
        to_camera, deviation_tr = _published_matrix(tr, f"{where}.calib: {calib_file} (Tr)")
        lidar, deviations = {}, {}
        for frame in {f for pair in pairs for f in pair}:
            pose, deviations[frame] = _published_matrix(camera[frame], f"{where}.poses: {poses_file}:{frame + 1}")
            lidar[frame] = to_camera.inverse() @ pose @ to_camera
        recall = self.recall.criterion(RECALL_KITTI, where)
        return tuple(FilePair(
            name=f"{self.name}/{i}-{j}", type="kitti", source=_inside(self.path, f"velodyne/{i:06d}.bin"),
            target=_inside(self.path, f"velodyne/{j:06d}.bin"), truth=(lidar[j].inverse() @ lidar[i]).matrix,
            recall=recall, initial_rotation_deg=self.initial_rotation_deg, folder=self.folder,
            notes=_note(f"{poses_file} (frames {i}, {j}) and {calib_file}", max(deviations[i], deviations[j],
                                                                               deviation_tr)))
            for i, j in pairs)


#: Where an ETH sequence folder keeps its scans (in the scanner's frame) and its Leica poses, in the order tried:
#: the ETH Research Collection's archives, then the layout of the original ASL pages.
ETH_SCANS = ("csv_local", "local_frame", ".")
ETH_POSES = ("csv_global/pose_scanner_leica.csv", "leica/pose_scanner_leica.csv", "global_frame/pose_scanner_leica.csv",
             "pose_scanner_leica.csv")


@attrs.frozen(kw_only=True)
class Eth:
    """A ``[[problems]]`` table of type eth: the rows of a libpointmatcher protocol over an ETH sequence folder.

    Each row: source its ``reading`` scan, target its ``reference``, start its ``iT`` (reading -> reference), truth
    its ``gT`` where the protocol has one, else ``inv(P_reference) P_reading`` of the Leica poses; named NAME/ROW
    (0 the first row below the header).
    """

    name: str = key(check=_name, read=read_str)
    type: str = key("eth", _is("eth"), read=read_str)
    path: str = key(read=read_str)  # the sequence folder
    protocol: str = key(read=read_str)  # relative to path (or dataset:eth-prbd/evaluations/protocols/NAME_protocol.csv)
    scans: str | None = key(None, read=read_str)  # the folder the protocol's names are in; default: found
    poses: str | None = key(None, read=read_str)  # pose_scanner_leica.csv; default: found
    initial_rotation_deg: tuple[float, float] = key((0.0, 0.0), _ends(_ANGLE), read=read_range, converter=_pair)
    recall: Recall = key(Recall(), read=table_of(Recall))
    folder: str = attrs.field(default="", eq=False)

    def specs(self, where: str = "") -> tuple[FilePair, ...]:
        from regpipe.datasets import layouts

        sequence = resolve_path(self.path, self.folder, f"{where}.path", "folder")
        protocol = resolve_path(_inside(self.path, self.protocol), self.folder, f"{where}.protocol", "file")
        try:
            rows = layouts.read_protocol(protocol)
        except InputError as exc:
            raise SpecError(f"{where}.protocol: {exc}") from None
        if self.scans is not None:
            scans = self.scans
            resolve_path(_inside(self.path, scans), self.folder, f"{where}.scans", "folder")
        else:
            scans = next((s for s in ETH_SCANS if (sequence / s / rows[0].reading).is_file()), None)
            if scans is None:
                raise SpecError(f"{where}.scans: no folder of {sequence} ({', '.join(ETH_SCANS)}) holds "
                                f"{rows[0].reading}, the protocol's first reading; give scans = FOLDER")
        poses = None
        if any(row.truth is None for row in rows):
            if self.poses is not None:
                poses_file = resolve_path(_inside(self.path, self.poses), self.folder, f"{where}.poses", "file")
            else:
                poses_file = next((sequence / p for p in ETH_POSES if (sequence / p).is_file()), None)
                if poses_file is None:
                    raise SpecError(f"{where}.poses: the protocol has no ground truth (gT columns) and {sequence} "
                                    f"has no pose_scanner_leica.csv ({', '.join(ETH_POSES)}); give poses = FILE")
            try:
                poses = layouts.read_leica_poses(poses_file)
            except InputError as exc:
                raise SpecError(f"{where}.poses: {exc}") from None
        recall = self.recall.criterion(RECALL_ETH, where)
        specs = []
        for number, row in enumerate(rows):
            at = f"{where}.protocol: {protocol}:{row.line}"
            written = {}
            for role in ("reading", "reference"):
                name = getattr(row, role)
                written[role] = _inside(self.path, name if scans == "." else f"{scans.rstrip('/')}/{name}")
                if not resolve_path(written[role], self.folder).is_file():
                    raise SpecError(f"{at}: {role} {name}: no such file in {sequence / scans}")
            deviation = 0.0
            if row.truth is not None:
                truth, deviation = _published_matrix(row.truth, f"{at} (gT)")
            else:
                ends = []
                for role in ("reading", "reference"):
                    scan = layouts.scan_number(getattr(row, role))
                    if scan not in poses:
                        raise SpecError(f"{at}: {role} {getattr(row, role)} has no pose in {poses_file}")
                    pose, pose_deviation = _published_matrix(poses[scan], f"{where}.poses: {poses_file} (scan {scan})")
                    ends.append(pose)
                    deviation = max(deviation, pose_deviation)
                truth = ends[1].inverse() @ ends[0]
            initial = None
            if row.initial is not None:
                start, start_deviation = _published_matrix(row.initial, f"{at} (iT)")
                initial, deviation = start.matrix, max(deviation, start_deviation)
            specs.append(FilePair(
                name=f"{self.name}/{number}", type="eth", source=written["reading"], target=written["reference"],
                truth=truth.matrix, initial=initial, recall=recall, initial_rotation_deg=self.initial_rotation_deg,
                folder=self.folder, notes=_note(f"{protocol}:{row.line}", deviation)))
        return tuple(specs)


ProblemSpec = Union[Synthetic, ScanPair, FilePair]
SPEC_TYPES: dict[str, type] = {"synthetic": Synthetic, "scan-pairs": ScanPair,  # by the ``type`` each holds
                               **{kind: FilePair for kind in FILE_TYPES}}
_PROBLEM_TABLES: dict[str, type] = {"synthetic": Synthetic, "scan-pairs": ScanPairs, "pair": Pair,  # by the table's
                                    "3dmatch": ThreeDMatch, "kitti": Kitti, "eth": Eth}


def spec_from_dict(data: Mapping[str, Any]) -> ProblemSpec:
    """The problem spec that ``attrs.asdict`` of one gave (a task's payload, after its trip as JSON)."""
    return SPEC_TYPES[data["type"]](**data)


def _problem_table(entry: Any, where: str) -> type:
    """The class of a ``[[problems]]`` table: its ``type``'s."""
    kind = entry.get("type", "synthetic") if isinstance(entry, Mapping) else "synthetic"  # not a table: said later
    read_str(kind, f"{where}.type")
    if kind not in _PROBLEM_TABLES:
        raise SpecError(f"{where}.type: must be 'synthetic' or 'scan-pairs' (the Bunny), or 'pair', '3dmatch', 'kitti' "
                        f"or 'eth' (files), got {kind!r}")
    return _PROBLEM_TABLES[kind]


def _read_problems(value: Any, where: str) -> tuple[ProblemSpec, ...]:
    if not isinstance(value, list) or not value:
        raise SpecError(f"{where}: expected a non-empty array of tables ([[problems]]), got {value!r}")
    specs = []
    folder = _FOLDER.get()
    for i, entry in enumerate(value):
        at = f"{where}[{i}]"
        table = _problem_table(entry, at)
        given = {"folder": folder} if "folder" in attrs.fields_dict(table) else {}
        specs += from_table(table, entry, at, **given).specs(at)
    names = [spec.name for spec in specs]
    duplicate = next((name for name in names if names.count(name) > 1), None)
    if duplicate:
        raise SpecError(f"{where}: name {duplicate!r} is used twice")
    return tuple(specs)


@attrs.frozen(kw_only=True)
class PipelineSpec:
    """A ``[pipelines.NAME]`` table: one pipeline's parts (a part not named is pipeline.DEFAULT_*)."""

    name: str = attrs.field(validator=_Checked(_name))  # the table's name, not a key in it
    sampler: ComponentSpec = key(DEFAULT_SAMPLER, read=read_spec, converter=parse_spec)
    target_sampler: ComponentSpec | None = key(None, read=read_spec,
                                               converter=attrs.converters.optional(parse_spec))  # None: sampler's
    index: ComponentSpec = key(DEFAULT_INDEX, read=read_spec, converter=parse_spec)
    coarse: ComponentSpec | None = key(None, read=read_spec,
                                       converter=attrs.converters.optional(parse_spec))  # None: no coarse stage
    registrar: ComponentSpec = key(DEFAULT_REGISTRAR, read=read_spec, converter=parse_spec)


#: A pipeline's parts: (component kind, PipelineSpec field), in the order a run uses them.
PARTS = (("sampler", "sampler"), ("sampler", "target_sampler"), ("index", "index"), ("registrar", "coarse"),
         ("registrar", "registrar"))


def _read_pipelines(value: Any, where: str) -> tuple[PipelineSpec, ...]:
    if not isinstance(value, Mapping) or not value:
        raise SpecError(f"{where}: expected a table of named pipelines ([pipelines.NAME]), got {value!r}")
    pipelines = []
    for name, entry in value.items():
        at = f"{where}.{name}"
        reason = _name(name)
        if reason:
            raise SpecError(f"{at}: bad pipeline name ({reason})")
        pipelines.append(from_table(PipelineSpec, entry, at, name=name))
    return tuple(pipelines)


@attrs.frozen(kw_only=True)
class _File:
    """A whole config file."""

    bench: BenchSettings = key(BenchSettings(), read=table_of(BenchSettings))
    problems: tuple[ProblemSpec, ...] = key(read=_read_problems)
    pipelines: tuple[PipelineSpec, ...] = key(read=_read_pipelines)


@attrs.frozen(kw_only=True)
class BenchConfig:
    """A sweep as its config file says it (scan pairs one problem spec each), ``[bench]``'s keys flat.

    Its defaults are those of the tables (BenchSettings, Success); its checks the same, so that
    ``attrs.evolve(config, trials=...)`` (``--trials``, ``--time-limit``) is checked too.
    """

    problems: tuple[ProblemSpec, ...]
    pipelines: tuple[PipelineSpec, ...]
    trials: int = attrs.field(validator=_Checked(_TRIALS))
    seed: int = attrs.field(validator=_Checked(_SEED))
    time_limit_s: float = attrs.field(validator=_Checked(_time_limit))
    success_rotation_deg: float = attrs.field(validator=_Checked(_positive))
    success_translation_rel: float = attrs.field(validator=_Checked(_positive))
    source: str = ""  # the file it came from, for messages

    def problem_spec(self, name: str) -> ProblemSpec:
        return next(spec for spec in self.problems if spec.name == name)

    def pipeline(self, name: str) -> PipelineSpec:
        return next(spec for spec in self.pipelines if spec.name == name)


def parse_config(data: Mapping[str, Any], source: str = "", folder: str | Path | None = None) -> BenchConfig:
    """The sweep ``data`` describes; relative paths in it start at ``folder`` (default: the folder of the ``source``
    file; without one, the current folder)."""
    if folder is None:
        folder = str(Path(source).resolve().parent) if source else ""
    token = _FOLDER.set(str(folder))
    try:
        file = from_table(_File, data, "")
    finally:
        _FOLDER.reset(token)
    bench = file.bench
    reason = too_many_tasks(len(file.problems), len(file.pipelines), bench.trials)
    if reason:
        raise SpecError(f"bench.trials: {reason}")
    return BenchConfig(problems=file.problems, pipelines=file.pipelines, trials=bench.trials, seed=bench.seed,
                       time_limit_s=bench.time_limit_s, success_rotation_deg=bench.success.rotation_deg,
                       success_translation_rel=bench.success.translation_rel, source=source)


def load_config(path: str | Path, folder: str | Path | None = None) -> BenchConfig:
    """The sweep the TOML file at ``path`` describes; its relative paths start at ``folder`` (default: the file's)."""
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
        return parse_config(data, str(path), folder)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None


def check_components(config: BenchConfig, registry=None) -> None:
    """Build every pipeline's components once, so a misspelt name fails before the sweep starts."""
    from regpipe.registry import default_registry

    registry = registry or default_registry()
    parts = [("sampler", spec.base_sampler, f"problems[{i}].base_sampler")
             for i, spec in enumerate(config.problems) if getattr(spec, "base_sampler", None) is not None]
    parts += [(kind, getattr(pipeline, part), f"pipelines.{pipeline.name}.{part}")
              for pipeline in config.pipelines for kind, part in PARTS if getattr(pipeline, part) is not None]
    for kind, spec, where in parts:
        try:
            registry.create(kind, spec, where=where)
        except SpecError as exc:
            raise SpecError(f"{config.source}: {exc}" if config.source else str(exc)) from None
