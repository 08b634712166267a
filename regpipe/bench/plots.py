"""PNG pictures of a sweep (matplotlib, no screen needed), from its records (regpipe/record.py) and summary rows.

Every figure takes ``colours`` (pipeline -> colour, :func:`colours`), so one pipeline has one colour in all of a
report's figures; each returns the path it wrote (None when it has nothing to show) and, where lines can be
missing, says why in ``missing`` (pipeline -> reason) for the caption.
"""

from __future__ import annotations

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


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "problem"


def colours(pipelines) -> Colours:
    """One colour per pipeline, by sorted name: the same in every figure of a report."""
    from matplotlib import colormaps

    names = sorted(set(pipelines))
    palette = colormaps["tab10" if len(names) <= 10 else "tab20"]
    return {name: palette(i % palette.N) for i, name in enumerate(names)}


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
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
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
    if axes[0, 1].get_legend_handles_labels()[0]:  # no finished trial, no line: a legend would only warn
        axes[0, 1].legend(fontsize="small")
    fig.suptitle(f"{problem}: the fine registrar's error, median over trials")
    return _save(fig, out / f"convergence_{slug(problem)}.png")


def _success_rate_by(records: list[RunRecord], field: str, edges: np.ndarray, ax, palette: Colours,
                     fixed_edges: bool) -> None:
    """One line per pipeline: its success rate over the records whose ``field`` falls in each bin."""
    centres = 0.5 * (edges[:-1] + edges[1:])
    for pipeline in sorted({r.pipeline for r in records}):
        mine = [r for r in records if r.pipeline == pipeline and getattr(r, field) is not None]
        which = np.digitize([getattr(r, field) for r in mine], edges) - 1
        if not fixed_edges:
            which = np.clip(which, 0, len(centres) - 1)
        rate = [np.mean([bool(r.success) for r, w in zip(mine, which) if w == b]) if (which == b).any() else np.nan
                for b in range(len(centres))]
        ax.plot(centres, rate, "o-", color=palette.get(pipeline), label=pipeline)
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")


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
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    _success_rate_by(records, "initial_rotation_deg", edges, ax, _palette((r.pipeline for r in records), colours), fixed_edges=False)
    ax.set_xlabel("initial rotation error [deg] (bin centres)")
    ax.set_title("Success rate against the rotation to undo, all problems pooled")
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
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    _success_rate_by(records, "overlap", edges, ax, _palette((r.pipeline for r in records), colours), fixed_edges=True)
    ax.set_xlabel(f"overlap: fraction of the source the target sees (bins {width:g} wide)")
    ax.set_xlim(0, 1)
    ax.set_title("Success rate against overlap, all problems pooled")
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
    """Median rotation error against median total time: a small point per (problem, pipeline), a large one per
    pipeline (the median over its problems), the pipelines no other beats on both joined (the Pareto front)."""
    rows = [r for r in rows if r["total_s_median"] is not None and r["rotation_error_deg_median"] is not None]
    if not rows:
        return None
    plt = _pyplot()
    palette = _palette((r["pipeline"] for r in rows), colours)
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    floor = 1e-6  # exact copies register to 1e-14 deg: drawn here, so the axis keeps its resolution where it matters
    pooled = {}
    for pipeline in sorted({r["pipeline"] for r in rows}):
        mine = [r for r in rows if r["pipeline"] == pipeline]
        times = [r["total_s_median"] for r in mine]
        errors = [max(r["rotation_error_deg_median"], floor) for r in mine]
        ax.scatter(times, errors, color=palette.get(pipeline), s=12, alpha=0.35, linewidths=0)
        pooled[pipeline] = (float(np.median(times)), float(np.median(errors)))
        ax.scatter(*pooled[pipeline], color=palette.get(pipeline), s=110, edgecolors="black", linewidths=0.8,
                   label=pipeline, zorder=3)
    front = sorted(point for point in pooled.values() if _on_front(point, list(pooled.values())))
    if len(front) > 1:
        ax.plot(*zip(*front), color="black", linewidth=0.8, linestyle="--", zorder=2)
    ax.set_xscale("log")
    ax.set_yscale("log")
    _plain_log(ax.xaxis)
    _plain_log(ax.yaxis)
    ax.set_xlabel("median total time per trial [s] (log)")
    ax.set_ylabel(f"median final rotation error [deg] (log; below {floor:g} drawn at it)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Error against time; lower left is better")
    return _save(fig, out / "pareto.png")


def _on_front(point: tuple[float, float], others: list[tuple[float, float]], tie: float = 0.01) -> bool:
    """No other point is at least as good on both and better on one; errors within ``tie`` (relative) of each other
    count as equal (two pipelines ending on the same optimum differ by 1e-8 degrees, which says nothing)."""
    time, error = point

    def beats(t: float, e: float) -> bool:
        same_error = abs(e - error) <= tie * max(e, error)
        return t <= time and (e <= error or same_error) and (t < time or (e < error and not same_error))

    return not any(beats(t, e) for t, e in others)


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
    fig, panels = plt.subplots(1, len(stages), figsize=(4 * len(stages), 4), constrained_layout=True,
                               sharex=True, sharey=True, squeeze=False)
    for ax, (title, transform) in zip(panels[0], stages):
        ax.scatter(*((target - centre) @ view).T, s=0.5, color="0.65", label="target")
        ax.scatter(*((transform.apply(source) - centre) @ view).T, s=0.5, color=colour or "tab:red",
                   label="source")
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    panels[0, 0].legend(markerscale=10, fontsize="small", loc="upper right")
    fig.suptitle(f"{problem}: {caption}", fontsize="medium")
    return _save(fig, out / f"aligned_{slug(problem)}.png", dpi=90)
