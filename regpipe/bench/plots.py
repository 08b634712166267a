"""PNG pictures of a sweep (matplotlib, no screen needed), from its records (regpipe/record.py) and summary rows.

Every figure takes ``colours`` (pipeline -> colour, :func:`colours`), so one pipeline has one colour in all of a
report's figures; each returns the path it wrote (None when it has nothing to show) and, where lines can be
missing, says why in ``missing`` (pipeline -> reason) for the caption.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np

from regpipe.bench.summary import groups
from regpipe.files import atomic_write
from regpipe.record import RunRecord, as_records

Colours = dict[str, tuple[float, float, float, float]]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int = 100) -> Path:
    """Write ``fig`` as a PNG that replaces ``path`` whole (a failed write leaves the old picture); close it."""
    try:
        with atomic_write(path, "wb") as stream:
            fig.savefig(stream, format="png", dpi=dpi)
    finally:
        _pyplot().close(fig)
    return path


def _plain_log(axis) -> None:
    """Log-axis labels as plain numbers (0.1, 1, 10); on an axis spanning under two decades the 2s and 5s too."""
    from matplotlib.ticker import FuncFormatter

    def minor(value, _) -> str:
        low, high = sorted(axis.get_view_interval())
        if low <= 0 or high / low > 100:
            return ""
        return f"{value:g}" if f"{value:.0e}"[0] in "25" else ""

    axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    axis.set_minor_formatter(FuncFormatter(minor))


#: Longest slug: file names stay far below the 255 bytes filesystems allow, whatever the problem's name.
SLUG_LENGTH = 80


def slug(text: str) -> str:
    """A file-name-safe form of ``text``, unique to it: where flattening characters ("a/b" and "a_b", "bünny" and
    "bänny") or cutting a long name could make two names one, a hash of the name is appended."""
    flat = re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_.") or "problem"
    if flat == text and len(text) <= SLUG_LENGTH:
        return flat
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:10]
    return f"{flat[:SLUG_LENGTH - 11].rstrip('_.')}-{digest}"


#: The target's colour in the aligned-cloud pictures: a grey no pipeline's colour is (colours leaves greys out).
TARGET_COLOUR = "0.7"


def _greyish(colour) -> bool:
    r, g, b = colour[:3]
    return max(r, g, b) - min(r, g, b) < 0.1


def colours(pipelines) -> Colours:
    """One colour per pipeline, by sorted name: the same in every figure of a report, no two alike and none grey
    (the target's colour): tab10 without its grey up to 9 pipelines, tab20 without its greys up to 18, beyond
    that hues evenly spaced around the colour wheel at two lightnesses."""
    from matplotlib import colormaps
    from matplotlib.colors import hsv_to_rgb, to_rgba

    names = sorted(set(pipelines))
    base = [c for c in colormaps["tab10"].colors if not _greyish(c)]
    if len(names) > len(base):
        base = [c for c in colormaps["tab20"].colors if not _greyish(c)]
    if len(names) > len(base):
        base = [hsv_to_rgb((i / len(names), 0.85, 0.9 if i % 2 else 0.6)) for i in range(len(names))]
    return {name: to_rgba(base[i]) for i, name in enumerate(names)}


def _palette(pipelines, given: Colours | None) -> Colours:
    return given if given is not None else colours(pipelines)


def missing_lines(trials: list[RunRecord]) -> str | None:
    """Why a pipeline has no convergence line, or None when it has one."""
    ok = [t for t in trials if t.status == "ok"]
    if any(t.history for t in ok):
        return None
    if not ok:
        statuses = sorted({t.status for t in trials})
        return "every trial " + (" or ".join("timed out" if s == "timeout" else "failed" for s in statuses))
    return "no per-iteration history (the registrar reports only its result)"


def _curves(trials: list[RunRecord], key: str):
    """Per iteration: median elapsed time, and the 25th, 50th and 75th percentiles of the error over trials (a
    finished trial holds its last value)."""
    curves = [t.history for t in trials if t.status == "ok" and t.history]
    if not curves:
        return None
    length = max(len(c) for c in curves)
    # None (an undefined error) is NaN here
    padded_error = np.array([[getattr(c[min(i, len(c) - 1)], key) for i in range(length)] for c in curves],
                            dtype=float)
    padded_time = np.array([[c[min(i, len(c) - 1)].elapsed_s for i in range(length)] for c in curves], dtype=float)
    low, median, high = np.percentile(padded_error, [25, 50, 75], axis=0)
    return np.arange(length), np.median(padded_time, axis=0), median, low, high


def convergence(records: list[RunRecord | dict], problem: str, out: Path, thresholds: tuple[float, float],
                colours: Colours | None = None, missing: dict[str, str] | None = None) -> Path:
    """Rotation and translation error against time and against iteration, one line per pipeline: the median over
    trials, shaded between the quartiles.  Pipelines without a line are named in ``missing`` with the reason."""
    plt = _pyplot()
    records = as_records(records)
    palette = _palette((r.pipeline for r in records), colours)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), layout="constrained")
    by_pipeline = {pipe: rs for (prob, pipe), rs in groups(records).items() if prob == problem}
    floor = 1e-12
    for pipeline, trials in sorted(by_pipeline.items()):
        reason = missing_lines(trials)
        if reason is not None:
            if missing is not None:
                missing[pipeline] = reason
            continue
        colour = palette.get(pipeline)
        for row, (key, threshold) in enumerate((("rotation_error_deg", thresholds[0]),
                                                ("translation_error_rel", thresholds[1]))):
            iterations, times, errors, low, high = _curves(trials, key)
            errors, low, high = (np.maximum(v, floor) for v in (errors, low, high))
            axes[row, 0].plot(times, errors, color=colour, label=pipeline)
            axes[row, 1].plot(iterations, errors, color=colour, label=pipeline)
            axes[row, 1].fill_between(iterations, low, high, color=colour, alpha=0.15, linewidth=0)
            reached = np.flatnonzero(errors < threshold)
            if reached.size:  # time-to-accuracy of the median curve
                axes[row, 0].plot(times[reached[0]], errors[reached[0]], "o", color=colour)
    for row, (label, threshold) in enumerate((("rotation error [deg]", thresholds[0]),
                                              ("translation error / diagonal", thresholds[1]))):
        for col, xlabel in enumerate(("registration time [s]", "iteration")):
            ax = axes[row, col]
            ax.set_yscale("log")
            ax.axhline(threshold, color="grey", linestyle="--", linewidth=0.8)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 1].get_legend_handles_labels()
    if handles:  # no finished trial, no line: a legend would only warn; outside the axes, off the curves
        fig.legend(handles, labels, fontsize="small", loc="outside right upper")
    fig.suptitle(f"{problem}: the fine registrar's error, median over trials")
    return _save(fig, out / f"convergence_{slug(problem)}.png")


def _success_rate_by(records: list[RunRecord], field: str, edges: np.ndarray, palette: Colours,
                     fixed_edges: bool, xlabel: str, title: str):
    """A small multiple per pipeline: its success rate over the records whose ``field`` falls in each bin (one
    panel each, same axes, so lines that would lie on each other can all be read); the figure."""
    plt = _pyplot()
    centres = 0.5 * (edges[:-1] + edges[1:])
    pipelines = sorted({r.pipeline for r in records})
    columns = min(4, len(pipelines))
    rows = -(-len(pipelines) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 2.4 * rows + 0.6), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")
    for ax, pipeline in zip(axes.flat, pipelines):
        mine = [r for r in records if r.pipeline == pipeline and getattr(r, field) is not None]
        which = np.digitize([getattr(r, field) for r in mine], edges) - 1
        if not fixed_edges:
            which = np.clip(which, 0, len(centres) - 1)
        rate = [np.mean([bool(r.success) for r, w in zip(mine, which) if w == b]) if (which == b).any() else np.nan
                for b in range(len(centres))]
        ax.plot(centres, rate, "o-", color=palette.get(pipeline))
        ax.set_title(pipeline, fontsize="small", color=palette.get(pipeline))
        ax.set_ylim(-0.05, 1.05)
        ax.grid(True, alpha=0.3)
    for ax in axes.flat[len(pipelines):]:
        ax.set_visible(False)
    fig.supylabel("success rate")
    fig.supxlabel(xlabel)
    fig.suptitle(title)
    return fig


def success_by_angle(records: list[RunRecord | dict], out: Path, bins: int = 6,
                     colours: Colours | None = None) -> Path | None:
    """Success rate against the initial rotation angle, per pipeline, pooled over problems."""
    records = as_records(records)
    angles = [r.initial_rotation_deg for r in records if r.initial_rotation_deg is not None]
    if not angles:
        return None
    plt = _pyplot()
    edges = np.linspace(min(angles), max(angles) + 1e-9, bins + 1)
    if edges[-1] - edges[0] < 1e-6:
        edges = np.array([edges[0] - 0.5, edges[0] + 0.5])
    fig = _success_rate_by(records, "initial_rotation_deg", edges, _palette((r.pipeline for r in records), colours),
                           False, "initial rotation error [deg] (bin centres)",
                           "Success rate against the rotation to undo, all problems pooled")
    return _save(fig, out / "success_by_angle.png")


def success_by_overlap(records: list[RunRecord | dict], out: Path, width: float = 0.1,
                       colours: Colours | None = None) -> Path | None:
    """Success rate against the overlap of source and target (bins ``width`` wide), per pipeline, pooled over
    problems; None unless the records span more than one bin (a sweep of one overlap says nothing here)."""
    records = [r for r in as_records(records) if r.overlap is not None]
    edges = np.arange(0.0, 1.0 + width, width)
    edges[-1] = 1.0 + 1e-9  # an overlap of 1 falls in the last bin
    if len({int(np.digitize(r.overlap, edges)) for r in records}) < 2:
        return None
    fig = _success_rate_by(records, "overlap", edges, _palette((r.pipeline for r in records), colours), True,
                           f"overlap: fraction of the source the target sees (bins {width:g} wide)",
                           "Success rate against overlap, all problems pooled")
    fig.axes[0].set_xlim(0, 1)
    return _save(fig, out / "success_by_overlap.png")


STAGES = (("sample_s_median", "sample"), ("index_build_s_median", "index build"), ("coarse_s_median", "coarse"),
          ("register_s_median", "register"))


def stage_times(rows: list[dict], out: Path, colours: Colours | None = None) -> Path | None:
    """Median time of each stage per pipeline (the median of its problems' medians), on a log axis so that
    millisecond stages show beside second ones; a stage a pipeline does not have is left out."""
    rows = [r for r in rows if r["total_s_median"] is not None]
    if not rows:
        return None
    plt = _pyplot()
    pipelines = sorted({r["pipeline"] for r in rows})
    fig, ax = plt.subplots(figsize=(9, max(3.0, 0.45 * len(pipelines) * len(STAGES) / 2 + 1.5)),
                           constrained_layout=True)
    stage_colours = _pyplot().get_cmap("Set2")
    height = 0.8 / len(STAGES)
    for s, (key, label) in enumerate(STAGES):
        values = []
        for pipeline in pipelines:
            mine = [r[key] for r in rows if r["pipeline"] == pipeline and r.get(key) is not None]
            values.append(float(np.median(mine)) if mine else np.nan)
        values = np.array(values)
        shown = np.isfinite(values) & (values > 0)
        y = np.arange(len(pipelines)) + (s - (len(STAGES) - 1) / 2) * height
        ax.barh(y[shown], values[shown], height=height, color=stage_colours(s), label=label)
    ax.set_xscale("log")
    _plain_log(ax.xaxis)
    ax.set_yticks(np.arange(len(pipelines)), pipelines)
    ax.invert_yaxis()
    ax.set_xlabel("median time [s] (log scale)")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Where the time goes: median per stage, over problems")
    return _save(fig, out / "stage_times.png")


def pareto(rows: list[dict], out: Path, colours: Colours | None = None) -> Path | None:
    """Success rate against median total time, one point per pipeline (over all its problems' trials), labelled
    with its median rotation error; the pipelines no other is both as successful and faster than (the Pareto
    front) in colour and joined, the dominated ones grey."""
    rows = [r for r in rows if r["total_s_median"] is not None]
    if not rows:
        return None
    plt = _pyplot()
    palette = _palette((r["pipeline"] for r in rows), colours)
    pooled = {}
    for pipeline in sorted({r["pipeline"] for r in rows}):
        mine = [r for r in rows if r["pipeline"] == pipeline]
        trials = sum(r["trials"] for r in mine)
        success = sum(r["success_rate"] * r["trials"] for r in mine) / trials
        errors = [r["rotation_error_deg_median"] for r in mine if r["rotation_error_deg_median"] is not None]
        pooled[pipeline] = (float(np.median([r["total_s_median"] for r in mine])), success,
                            float(np.median(errors)) if errors else None)
    front = pareto_front({p: (t, s) for p, (t, s, _) in pooled.items()})
    fig, ax = plt.subplots(figsize=(9, 5), layout="constrained")
    for pipeline, (time, success, error) in sorted(pooled.items(), key=lambda item: item[0] not in front):
        on = pipeline in front
        degrees = "-" if error is None else f"{error:.2g}"
        ax.scatter(time, success, s=110 if on else 60, color=palette.get(pipeline) if on else "0.8",
                   edgecolors="black", linewidths=0.8 if on else 0.3, zorder=3 if on else 2,
                   label=f"{pipeline}: {degrees} deg" + ("" if on else " (dominated)"))
        if on:  # the front only: dominated points often share a success rate, and their labels would pile up
            ax.annotate(f"{pipeline}\n{degrees} deg", (time, success), textcoords="offset points", xytext=(7, 4),
                        fontsize="x-small")
    line = sorted((pooled[p][0], pooled[p][1]) for p in front)
    if len(line) > 1:
        ax.plot(*zip(*line), color="black", linewidth=0.8, linestyle="--", zorder=2)
    ax.set_xscale("log")
    _plain_log(ax.xaxis)
    ax.set_xlabel("median total time per trial [s] (log; the median over the pipeline's problems)")
    ax.set_ylabel("success rate, all trials")
    ax.set_ylim(-0.05, 1.1)
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(fontsize="small", loc="outside right upper", title="median rotation error", title_fontsize="small")
    ax.set_title("Success against time; upper left is better", loc="left", fontsize="medium")
    return _save(fig, out / "pareto.png")


def pareto_front(points: dict[str, tuple[float, float]]) -> set[str]:
    """The names whose (time, success rate) no other point beats: as fast or faster and as successful or more,
    better on one (two pipelines with the same time and success are both on it)."""
    return {name for name, (time, success) in points.items()
            if not any(t <= time and s >= success and (t < time or s > success) for t, s in points.values())}


def aligned_clouds(problem: str, source: np.ndarray, target: np.ndarray, stages, caption: str, out: Path,
                   colour=None, points: int = 2500) -> Path:
    """The source over the target at each of ``stages`` ((title, RigidTransform moving the source), e.g. the start,
    after the coarse stage, after registration), projected orthographically onto the target's two main axes
    (PCA: a view along its thinnest direction), at most ``points`` points of each cloud."""
    plt = _pyplot()
    pick = np.random.default_rng(0)  # a random subset: a strided one draws moire patterns on scan lines
    target = target[np.sort(pick.permutation(len(target))[:points])]
    source = source[np.sort(pick.permutation(len(source))[:points])]
    centre = target.mean(axis=0)
    _, _, axes = np.linalg.svd(target - centre, full_matrices=False)
    view = axes[:2].T  # the plane the target spreads most in
    fig, panels = plt.subplots(1, len(stages), figsize=(4 * len(stages), 4.4), layout="constrained",
                               sharex=True, sharey=True, squeeze=False)
    for ax, (title, transform) in zip(panels[0], stages):
        ax.scatter(*((target - centre) @ view).T, s=0.5, color=TARGET_COLOUR, label="target")
        ax.scatter(*((transform.apply(source) - centre) @ view).T, s=0.5, color=colour or "tab:red",
                   label="source")
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.legend(*panels[0, 0].get_legend_handles_labels(), markerscale=10, fontsize="small", loc="outside lower center",
               ncols=2)
    fig.suptitle(f"{problem}: {caption}", fontsize="medium")
    return _save(fig, out / f"aligned_{slug(problem)}.png", dpi=90)
