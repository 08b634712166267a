"""PNG pictures of a sweep (matplotlib, no screen needed), from its records (regpipe/record.py) and summary rows."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from regpipe.bench.summary import groups
from regpipe.files import atomic_write
from regpipe.record import RunRecord, as_records


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Write ``fig`` as a PNG that replaces ``path`` whole (a failed write leaves the old picture); close it."""
    try:
        with atomic_write(path, "wb") as stream:
            fig.savefig(stream, format="png", dpi=110)
    finally:
        _pyplot().close(fig)
    return path


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "problem"


def _median_curves(trials: list[RunRecord], key: str):
    """Per iteration: median elapsed time and median error over trials (a finished trial holds its last value)."""
    curves = [t.history for t in trials if t.status == "ok" and t.history]
    if not curves:
        return None
    length = max(len(c) for c in curves)
    # None (an undefined error) is NaN here
    padded_error = np.array([[getattr(c[min(i, len(c) - 1)], key) for i in range(length)] for c in curves],
                            dtype=float)
    padded_time = np.array([[c[min(i, len(c) - 1)].elapsed_s for i in range(length)] for c in curves], dtype=float)
    return np.arange(length), np.median(padded_time, axis=0), np.median(padded_error, axis=0)


def convergence(records: list[RunRecord | dict], problem: str, out: Path, thresholds: tuple[float, float]) -> Path:
    """Rotation and translation error against time and against iteration, one line per pipeline."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    by_pipeline = {pipe: rs for (prob, pipe), rs in groups(records).items() if prob == problem}
    floor = 1e-12
    for pipeline, trials in sorted(by_pipeline.items()):
        for row, (key, threshold) in enumerate((("rotation_error_deg", thresholds[0]),
                                                ("translation_error_rel", thresholds[1]))):
            curves = _median_curves(trials, key)
            if curves is None:
                continue
            iterations, times, errors = curves
            errors = np.maximum(errors, floor)
            line, = axes[row, 0].plot(times, errors, label=pipeline)
            axes[row, 1].plot(iterations, errors, color=line.get_color(), label=pipeline)
            reached = np.flatnonzero(errors < threshold)
            if reached.size:  # time-to-accuracy of the median curve
                axes[row, 0].plot(times[reached[0]], errors[reached[0]], "o", color=line.get_color())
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
    fig.suptitle(f"{problem}: median error over trials (dots: time to accuracy; dashed: success threshold)")
    return _save(fig, out / f"convergence_{slug(problem)}.png")


def _success_rate_by(records: list[RunRecord], field: str, edges: np.ndarray, ax, fixed_edges: bool) -> None:
    """One line per pipeline: its success rate over the records whose ``field`` falls in each bin."""
    centres = 0.5 * (edges[:-1] + edges[1:])
    for pipeline in sorted({r.pipeline for r in records}):
        mine = [r for r in records if r.pipeline == pipeline and getattr(r, field) is not None]
        which = np.digitize([getattr(r, field) for r in mine], edges) - 1
        if not fixed_edges:
            which = np.clip(which, 0, len(centres) - 1)
        rate = [np.mean([bool(r.success) for r, w in zip(mine, which) if w == b]) if (which == b).any() else np.nan
                for b in range(len(centres))]
        ax.plot(centres, rate, "o-", label=pipeline)
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")


def success_by_angle(records: list[RunRecord | dict], out: Path, bins: int = 6) -> Path | None:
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
    _success_rate_by(records, "initial_rotation_deg", edges, ax, fixed_edges=False)
    ax.set_xlabel("initial rotation error [deg] (bin centres)")
    ax.set_title("Success rate against the rotation to undo, all problems pooled")
    return _save(fig, out / "success_by_angle.png")


def success_by_overlap(records: list[RunRecord | dict], out: Path, width: float = 0.1) -> Path | None:
    """Success rate against the overlap of source and target (bins ``width`` wide), per pipeline, pooled over
    problems; None unless the records span more than one bin (a sweep of one overlap says nothing here)."""
    records = [r for r in as_records(records) if r.overlap is not None]
    edges = np.arange(0.0, 1.0 + width, width)
    edges[-1] = 1.0 + 1e-9  # an overlap of 1 falls in the last bin
    if len({int(np.digitize(r.overlap, edges)) for r in records}) < 2:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    _success_rate_by(records, "overlap", edges, ax, fixed_edges=True)
    ax.set_xlabel(f"overlap: fraction of the source the target sees (bins {width:g} wide)")
    ax.set_xlim(0, 1)
    ax.set_title("Success rate against overlap, all problems pooled")
    return _save(fig, out / "success_by_overlap.png")


def stage_times(rows: list[dict], out: Path) -> Path | None:
    """Median time per stage, stacked, one bar per (problem, pipeline)."""
    rows = [r for r in rows if r["total_s_median"] is not None]
    if not rows:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(rows) + 2), 4.5), constrained_layout=True)
    x = np.arange(len(rows))
    bottom = np.zeros(len(rows))
    for key, label in (("sample_s_median", "sample"), ("index_build_s_median", "index build"),
                       ("coarse_s_median", "coarse"), ("register_s_median", "register")):
        values = np.array([r.get(key) or 0.0 for r in rows])
        ax.bar(x, values, bottom=bottom, label=label)
        bottom += values
    ax.set_xticks(x, [f"{r['problem']}\n{r['pipeline']}" for r in rows], rotation=60, ha="right", fontsize="small")
    ax.set_ylabel("median time [s]")
    ax.legend()
    return _save(fig, out / "stage_times.png")
