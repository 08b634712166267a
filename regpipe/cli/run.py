"""``regpipe run``: load two clouds, run one pipeline, print what came of it and, with ground truth, the verdict.

The run's data flows one way: ``Pipeline.run`` gives a RunReport; the RunRecord made from it (regpipe/record.py)
is what is printed, as JSON (``--json``) or as the table and the verdict, so both show the same numbers (a
bench task's record is the same type).  The report is read only to make the record and to move the source for
``--output``.
"""

from __future__ import annotations

import json
import sys

import attrs
import numpy as np

from regpipe import datasets
from regpipe.cli import child, clouds, tables
from regpipe.cli.parser import UsageError
from regpipe.io import write_cloud
from regpipe.kit import warmup
from regpipe.kit.convergence import rms_motion
from regpipe.kit.scale import scaled
from regpipe.metrics import rotation_error_deg
from regpipe.pipeline import Pipeline
from regpipe.spec import ComponentSpec, parse_spec
from regpipe.record import RunRecord
from regpipe.transform import RigidTransform, read_published
from regpipe.cli.guards import json_output

#: A start this far from the answer is beyond a local registrar: the hint names a coarse stage.
FAR_START_DEG = 30.0


def cmd_run(args) -> int:
    pipeline = Pipeline(args.sampler, args.target_sampler, args.index, args.registrar, coarse=args.coarse)
    initial = _published(args.init) if args.init else None
    truth = _published(args.ground_truth) if args.ground_truth else None
    source, target = clouds.load(args.source), clouds.load(args.target)
    if truth is None:
        names = clouds.dataset_name(args.source), clouds.dataset_name(args.target)
        if None not in names:
            truth = datasets.ground_truth(*names)
    if truth is None and args.fail_on_miss:
        raise UsageError("--fail-on-miss needs ground truth: --ground-truth FILE, or two datasets whose poses are "
                         "known (dataset:stanford-bunny-scans/...)")
    isolate = args.time_limit is not None or bool(child.plugin_parts(pipeline))  # native code may crash
    why_not = child.picklable(pipeline) if isolate else None
    if why_not is not None:
        if args.time_limit is not None:
            raise UsageError(f"--time-limit runs the pipeline in a child process, and its parts cannot be sent to "
                             f"one ({why_not})")
        print(f"regpipe: note: running the pipeline in this process, without crash isolation: its parts cannot be "
              f"sent to a child process ({why_not})", file=sys.stderr)
        isolate = False
    # stderr, so that --json's stdout stays the record: a line when numba starts compiling, one when that is done
    if isolate:
        report, warmed = child.run_in_child(pipeline, source, target, initial=initial, ground_truth=truth,
                                            seed=args.seed, label=_warmup_label(pipeline), on_compiling=_say_compiling,
                                            on_warmed=_say_compiled, time_limit_s=args.time_limit,
                                            debug=getattr(args, "debug", False))
    else:
        with warmup.watch(_say_compiling, label=_warmup_label(pipeline), on_warmed=_say_compiled) as warmed:
            report = pipeline.run(source, target, initial=initial, ground_truth=truth, seed=args.seed)
    if args.output:
        write_cloud(args.output, source.transformed(report.result.transform))
    thresholds = (args.success_rotation_deg, args.success_translation_rel)
    if truth is None:  # nothing to judge by: success stays null
        record = RunRecord.of(report)
    else:
        start = RigidTransform.identity() if initial is None else initial
        record = RunRecord.of(report, thresholds=thresholds, initial_rotation_deg=rotation_error_deg(start, truth))
    if args.json:
        print(json.dumps(record.to_dict()), file=json_output())
    else:
        _print_run(record, warmed, wide=args.wide)
        _print_verdict(record, thresholds)
        for line in hints(record, Cause.of(report, pipeline, source, parse_spec(args.registrar, where="--registrar")), coarse=args.coarse is not None,
                          init=args.init is not None):
            tables.print_line(f"hint: {line}")
    return 1 if args.fail_on_miss and record.success is False else 0


def _warmup_label(pipeline: Pipeline) -> str:
    """What a run warms up, for the compile time kept beside numba's cache (the parts' reprs: their parameters)."""
    return "run: " + " | ".join(repr(part) for part in (pipeline.sampler, pipeline.target_sampler, pipeline.index,
                                                         pipeline.coarse, pipeline.registrar))


def _say_compiling(estimate_s: float, measured: bool) -> None:
    print(f"regpipe: {warmup.compiling_line(estimate_s, measured)}", file=sys.stderr, flush=True)


def _say_compiled(warmed: warmup.Watch) -> None:
    if warmed.compiled:  # a run that loads from the cache says so in its table only
        print(f"regpipe: {warmup.warmed_line(warmed.seconds, warmed.compiled)}", file=sys.stderr, flush=True)


@attrs.frozen
class Cause:
    """What the hints after a run need beyond its record: the registrar's limits and how the run ended."""

    registrar: ComponentSpec  # the fine registrar's spec as given, for the suggested command
    max_iterations: int | None  # its iteration limit (None: it has none)
    last_step: float | None  # RMS motion of the source points by the last update (None: fewer than 2 states)
    coarse_voxel: float | None  # the coarse stage's voxel edge as run (None: no coarse stage, or none to tell)

    @classmethod
    def of(cls, report, pipeline: Pipeline, source, registrar: ComponentSpec) -> Cause:
        history = report.result.history
        last_step = None
        if len(history) >= 2:
            before, after = history[-2].transform, history[-1].transform
            step = after.compose(before.inverse())
            moved = before.apply(source.points[:: max(1, len(source) // 10000)])
            centre, spread = moved.mean(axis=0), np.cov(moved, rowvar=False, bias=True)
            last_step = float(rms_motion(step.rotation, step.translation, centre, spread))
        voxel = None
        if pipeline.coarse is not None and report.chosen is not None:
            voxel = getattr(scaled(pipeline.coarse, report.chosen.scale), "voxel_size", None)
        return cls(registrar, getattr(pipeline.registrar, "max_iterations", None), last_step, voxel)


def hints(record: RunRecord, cause: Cause, *, coarse: bool, init: bool) -> list[str]:
    """What to try after a run that missed (FAILED) or could not tell (no ground truth), by cause.

    In order: a coarse stage that found too few features (its voxel against the point spacing), a registrar
    that stopped at its iteration limit (how far its last update still moved the points), pairs that leave a
    motion free (which), a start too far off for a local registrar (a coarse stage).
    """
    if record.success is True:
        return []
    out = []
    start = record.initial_rotation_deg
    spacing = None if record.chosen is None else record.chosen["spacing"]
    c = record.coarse
    if c is not None and c.stop_reason == "too-few-correspondences":
        voxel = cause.coarse_voxel
        if voxel is not None and spacing:
            out.append(f"the coarse stage found too few features ({c.notes}); its voxel {voxel:.3g} is "
                       f"{voxel / spacing:.3g} point spacings ({spacing:.3g}): a voxel holds too few points for a "
                       f"feature, try --coarse \"NAME(voxel_size={2 * voxel:.3g})\"")
        else:
            out.append(f"the coarse stage found too few features ({c.notes}): try a coarser voxel_size")
    still_moving = record.stop_reason == "max-iterations"
    # a registrar still moving at its limit may get there from a few tens of degrees (the Bunny's scans do)
    far = FAR_START_DEG * (2 if still_moving else 1)
    if record.success is False and not coarse and start is not None and start > far:
        better = "a better " if init else ""
        out.append(f"the start is {start:.3g} deg off; a local registrar needs a start near the answer: add a "
                   f"coarse stage (--coarse fpfh-gnc) or give {better}--init")
    if record.stop_reason == "max-iterations":
        moved = ""
        if cause.last_step is not None:
            moved = f" while its last update still moved the points by {cause.last_step:.3g}"
            if spacing:
                moved += f" ({cause.last_step / spacing:.3g} point spacings)"
        more = ""
        if cause.max_iterations is not None:
            params = {**cause.registrar.params, "max_iterations": 2 * cause.max_iterations}
            spec = f"{cause.registrar.name}(" + ", ".join(f"{k}={v!r}" for k, v in params.items()) + ")"
            more = f' (--registrar "{spec}")'
        out.append(f"the registrar stopped at its iteration limit ({record.iterations}){moved}, not converged: "
                   f"raise max_iterations{more}")
    if record.stop_reason == "degenerate-correspondences":
        out.append(f"{record.notes or 'the pairs leave a motion free'}: the clouds' shared surface does not pin "
                   "that motion down; no start fixes it: register clouds that overlap on more varied surfaces")
    return out


def _published(path) -> RigidTransform:
    """A --init / --ground-truth file as published: a rotation block orthonormal only to 1e-3 (3DMatch's gt.log
    matrices, PCL's) is projected onto SO(3), with a warning line on stderr saying by how much (stdout stays the
    table or the JSON); beyond that, a one-line error."""
    transform, note = read_published(path)
    if note is not None:
        print(f"regpipe: warning: {note}", file=sys.stderr)
    return transform


def _g(error: float | None) -> str:
    """An error in 3 significant digits.  A measured error the record holds as null is one that overflowed
    (estimates are finite, so no error is NaN): shown as inf."""
    return "inf" if error is None else f"{error:.3g}"


def _stopped(stop_reason: str | None, converged: bool | None) -> str:
    return f"{stop_reason} ({'converged' if converged else 'not converged'})"


def _warmup_note(warmed: warmup.Watch | None) -> str:
    """After the warm-up's seconds: whether numba compiled (a cache miss, counted by regpipe.kit.warmup.watch) or
    loaded everything from its cache; nothing when nothing was warmed (warm already in this process)."""
    if warmed is None or not warmed.warmed:
        return ""
    return " (compiled; cached for later runs)" if warmed.compiled else " (loaded from cache)"


def _print_run(record: RunRecord, warmed: warmup.Watch | None = None, *, wide: bool = False) -> None:
    t = record.timings
    rows = [
        ["stop reason", _stopped(record.stop_reason, record.converged)],
        ["iterations", record.iterations],
        ["points (source / target)", f"{record.source_points} / {record.target_points}"],
        ["fitness", f"{record.fitness:.4f}" + ("" if record.fitness_bound is None
                                                else f" (source points within {record.fitness_bound:.3g} of the target)")],
        ["inlier rmse", f"{record.inlier_rmse:.6g}"],
    ]
    if record.rotation_error_deg is not None:  # with ground truth
        relative = record.translation_error_rel
        rows += [
            ["rotation error [deg]", _g(record.rotation_error_deg)],
            ["translation error", f"{_g(record.translation_error)} ({relative:.3g} of the target diagonal)"
             if relative is not None else f"{_g(record.translation_error)} (the target diagonal is 0)"],
        ]
    c = record.coarse
    if c is not None:
        rows.insert(0, ["coarse stage", _stopped(c.stop_reason, c.converged)
                        + ("" if c.rotation_error_deg is None else
                           f", {_g(c.rotation_error_deg)} deg / {_g(c.translation_error_rel)} of the diagonal off")
                        + (f"; {c.notes}" if c.notes else "")])
    stages = "sample / index / register / total" if t.coarse_s is None else "sample / index / coarse / register / total"
    times = [t.sample_s, t.index_build_s, t.register_s, t.total_s] if t.coarse_s is None else [
        t.sample_s, t.index_build_s, t.coarse_s, t.register_s, t.total_s]
    rows += [[f"time: {stages} [s]", " / ".join(f"{v:.3f}" for v in times)],
             ["warm-up before timing [s]", f"{t.warmup_s:.3f}" + _warmup_note(warmed)]]
    console = tables.console()
    tables.show(console, "regpipe run", ["", "value"], rows, wide=wide)
    if record.chosen is not None:
        console.print(chosen_line(record.chosen), highlight=False, soft_wrap=True)
    if record.notes:
        console.print(record.notes)


def chosen_line(chosen: dict) -> str:
    """One line: the point spacing measured and the lengths each stage took from it (Chosen.to_dict)."""
    parts = [f"{stage} " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items())
             for stage, values in (("registrar", chosen["registrar"]), ("coarse", chosen["coarse"])) if values]
    measured = f"point spacing {chosen['spacing']:.3g} (source {chosen['source_spacing']:.3g}), diagonal {chosen['diagonal']:.3g}"
    return f"from the data: {measured}; " + ("; ".join(parts) if parts else "nothing left to choose")


def _shown(value: float, limit: float) -> str:
    """``value`` in 3 significant digits, or more where fewer would put it on ``limit`` or the other side of it."""
    def side(x: float) -> int:
        return (x > limit) - (x < limit)

    for digits in (3, 6, 17):
        text = f"{value:.{digits}g}"
        if side(float(text)) == side(value):
            break
    return text


def _print_verdict(record: RunRecord, thresholds: tuple[float, float]) -> None:
    """The line that says whether the estimate met the thresholds (nothing without ground truth)."""
    if record.success is None:
        return
    rotation_limit, translation_limit = thresholds
    rotation, relative, start = record.rotation_error_deg, record.translation_error_rel, record.initial_rotation_deg
    started = f"started {start:.3g} deg off"
    c = record.coarse
    if c is not None and c.rotation_error_deg is not None:
        coarse_off = "" if c.translation_error_rel is None else f" / {100 * c.translation_error_rel:.3g}%"
        started += f", {c.rotation_error_deg:.3g} deg{coarse_off} after the coarse stage"
    shown_rotation, percent = _shown(rotation, rotation_limit), f"{100 * translation_limit:g}%"
    if relative is None:  # undefined: success was decided on an infinite relative error
        translation = f"translation {_g(record.translation_error)} (the target diagonal is 0: no relative error)"
    else:
        translation = f"translation {_shown(100 * relative, 100 * translation_limit)}%"
        translation += f" < {percent} of the diagonal" if record.success else f" of the diagonal (limit {percent})"
    if record.success:
        word, rotation_text = "[bold green]OK[/]", f"{shown_rotation} deg < {rotation_limit:g} deg ({started})"
    else:
        word, rotation_text = "[bold red]FAILED[/]", f"{shown_rotation} deg (limit {rotation_limit:g} deg, {started})"
    tables.print_line(f"rotation error {rotation_text}, {translation}", mark=word)
