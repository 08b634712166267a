"""The report's 3-D view: per problem, its best and its worst trial drawn in the page with WebGL, to turn and zoom.

Best: the trial of the problem's best pipeline (report.best_pipelines) with the lowest final rotation error; worst:
the finished trial of that problem, any pipeline, with the highest.  Each shows the target, the source at the start,
after the coarse stage (where there is one) and after registration.  The clouds are remade from the config as the
still picture's are (report.py passes its ``_problem_of``: the trial's problem from its seed; an argument, not an
import, since report.py imports this module and imports never circle back), thinned to at most ``POINTS`` points each by
a fixed seed, centred on the target, scaled by its diagonal and turned onto its principal axes, so that the first view
is the still picture's (along the target's thinnest direction).  The source travels once; its poses are 4x4 matrices
that the GPU applies.  Points are JSON numbers rounded to ``DECIMALS`` places of the diagonal.

The drawing library, regl (MIT; assets/README.md says where it came from), is inlined once per page with its licence,
beside this module's short glue (``GLUE``).  Without WebGL the problem's still picture (its "aligned" figure in the
Figures section) is shown in the canvas's place, its image data shared rather than copied into the page again; without
JavaScript a note links to it.
"""

from __future__ import annotations

import html
import json
from collections.abc import Callable, Sequence
from importlib import resources

import numpy as np

from regpipe.bench.plots import slug
from regpipe.record import RunRecord
from regpipe.transform import RigidTransform

#: The vendored library (regpipe/bench/assets): its file, its licence's file, and how the page names it.
LIBRARY = ("regl.min.js", "regl.LICENSE", "regl 2.1.1 (https://github.com/regl-project/regl)")
#: At most this many points of each cloud (target, source) per trial shown.
POINTS = 2000
#: Coordinates are rounded to this many decimals of the target's diagonal (1e-4: under a pixel zoomed in 10x).
DECIMALS = 4
#: Colours of the layers (CSS), the target a grey no layer is.
LAYERS = {"target": "#9a9a9a", "start": "#d62728", "coarse": "#ff7f0e", "final": "#1f77b4"}
LABELS = {"target": "target", "start": "source at start", "coarse": "source after coarse",
          "final": "source, final"}


# --------------------------------------------------------------------------- which trials

def _finished(record: RunRecord) -> bool:
    return record.status == "ok" and record.transform is not None and record.rotation_error_deg is not None


def choose(records: list[RunRecord], best: dict[str, dict],
           problems: Sequence[str] | None = None) -> dict[str, list[tuple[str, RunRecord]]]:
    """Per problem with a finished trial (of ``problems``, default all): [("best", record), ("worst", record)];
    one entry ("best and worst") when they are the same trial, only "worst" when the best pipeline finished no
    trial.  Ties go to the lower trial number, then the pipeline's name."""
    chosen: dict[str, list[tuple[str, RunRecord]]] = {}
    by_problem: dict[str, list[RunRecord]] = {}
    for record in records:
        if record.problem is not None and _finished(record):
            by_problem.setdefault(record.problem, []).append(record)
    wanted = sorted({r.problem for r in records if r.problem is not None}) if problems is None else problems
    for problem in wanted:
        finished = by_problem.get(problem, [])
        if not finished:
            continue
        row = best.get(problem)
        ours = [r for r in finished if row is not None and r.pipeline == row["pipeline"]]
        low = min(ours, key=lambda r: (r.rotation_error_deg, r.trial, r.pipeline)) if ours else None
        high = max(finished, key=lambda r: (r.rotation_error_deg, -r.trial, r.pipeline))
        if low is high:
            chosen[problem] = [("best and worst", low)]
        else:
            chosen[problem] = ([("best", low)] if low is not None else []) + [("worst", high)]
    return chosen


# --------------------------------------------------------------------------- the clouds

def subsample(points: np.ndarray, count: int = POINTS, seed: int = 0) -> np.ndarray:
    """At most ``count`` of ``points``' rows (the finite ones), a random subset by a fixed seed, in their order (as
    plots.aligned_clouds picks: a strided subset would draw moire patterns on scan lines)."""
    points = np.asarray(points, dtype=np.float64)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) <= count:
        return points
    return points[np.sort(np.random.default_rng(seed).permutation(len(points))[:count])]


def _numbers(values: np.ndarray) -> list[float]:
    """Rounded as float32 would keep them, and never -0.0 (two characters saved)."""
    return (np.round(values.astype(np.float32).astype(np.float64), DECIMALS) + 0.0).ravel().tolist()


def scene(source: np.ndarray, target: np.ndarray, count: int = POINTS
          ) -> tuple[dict, Callable[[RigidTransform], list[float]]]:
    """The JSON of one problem's clouds ({"target": [x, y, z, ...], "source": [...], "extent": the target's largest
    on-screen coordinate}) and a function that turns a RigidTransform (source into the target's frame) into its
    column-major 4x4 matrix for those coordinates."""
    target, source = subsample(target, count), subsample(source, count)
    centre = target.mean(axis=0)
    size = float(np.linalg.norm(target.max(axis=0) - target.min(axis=0))) or 1.0
    _, _, axes = np.linalg.svd(target - centre, full_matrices=False)
    if np.linalg.det(axes) < 0:  # a right-handed frame: a mirror would show the clouds the wrong way round
        axes[2] = -axes[2]
    own = source.mean(axis=0)  # the source about its own centre: small numbers

    def matrix(transform: RigidTransform) -> list[float]:
        # a target-frame point p shows at axes (p - centre) / size; the source's q' = (q - own) / size moves to
        # axes R q' + axes (R own + t - centre) / size
        rotation, translation = transform.matrix[:3, :3], transform.matrix[:3, 3]
        full = np.eye(4)
        full[:3, :3] = axes @ rotation
        full[:3, 3] = axes @ (rotation @ own + translation - centre) / size
        return [float(f"{v:.6g}") + 0.0 for v in full.T.ravel()]

    shown = (target - centre) @ axes.T / size
    clouds = {"target": _numbers(shown), "source": _numbers((source - own) / size),
              "extent": float(f"{np.abs(shown[:, :2]).max(initial=1e-3):.4g}")}  # the first view fits this in
    return clouds, matrix


def _stages(record: RunRecord, initial: RigidTransform) -> list[tuple[str, RigidTransform]]:
    stages = [("start", initial)]
    if record.coarse is not None and record.coarse.transform is not None:
        stages.append(("coarse", RigidTransform(np.array(record.coarse.transform))))
    stages.append(("final", RigidTransform(np.array(record.transform))))
    return stages


def problem_data(problem: str, trials: list[tuple[str, RunRecord]], config, problem_of,
                 count: int = POINTS) -> dict | None:
    """What the page draws of ``problem``: {"problem", "scenes": [clouds], "views": [{"label", "scene", "stages":
    {layer: matrix}}]}, each trial's clouds remade by ``problem_of(config, record)`` (report._problem_of); trials
    whose problem cannot be remade (a dataset gone, a config changed) are left out, and
    None when none is left.  Trials of the same clouds (the same trial, or a pair of scans) share them."""
    scenes: list[tuple] = []  # (source points, target points, clouds, matrix)
    views = []
    for role, record in trials:
        try:
            made = problem_of(config, record)
        except Exception:  # as report._aligned: the report goes on without it
            continue
        source, target = made.source.points, made.target.points
        index = next((i for i, (s, t, _, _) in enumerate(scenes)
                      if np.array_equal(s, source) and np.array_equal(t, target)), None)
        if index is None:
            index = len(scenes)
            scenes.append((source, target, *scene(source, target, count)))
        matrix, initial = scenes[index][3], made.initial
        error = record.rotation_error_deg
        views.append({
            "label": f"{role}: {record.pipeline}, trial {record.trial}, final rotation error {error:.3g} deg"
                     + ("" if record.success is None else (" (success)" if record.success else " (miss)")),
            "scene": index,
            "stages": {name: matrix(transform) for name, transform in _stages(record, initial)},
        })
    if not views:
        return None
    return {"problem": problem, "scenes": [clouds for _, _, clouds, _ in scenes], "views": views}


# --------------------------------------------------------------------------- the page

def _json(data) -> str:
    """JSON safe inside <script>: no "<" (so no "</script>"), no NaN or infinity (refused)."""
    return json.dumps(data, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def _box(data: dict, still: str | None) -> str:
    name = slug(data["problem"])
    choices = "".join(
        f'<label><input type="radio" name="view3d-{name}" value="{i}"{" checked" if i == 0 else ""}> '
        f"{html.escape(view['label'])}</label><br>" for i, view in enumerate(data["views"]))
    legend = "".join(
        f'<label data-layer="{layer}" style="margin-right:1em"><input type="checkbox" checked> '
        f'<span class="swatch" style="background:{colour}"></span>{LABELS[layer]}</label>'
        for layer, colour in LAYERS.items())
    fallback = (f'the still picture of {html.escape(data["problem"])} (the best pipeline\'s median trial) in the '
                '<a href="#figures">figures</a> above' if still else "no still picture of this problem")
    return (f'<div class="view3d" id="view3d-{name}" data-still="{html.escape(still or "")}" style="margin:1em 0 2em">'
            f'<h3>{html.escape(data["problem"])}</h3><div>{choices}</div>'
            f'<canvas width="640" height="420" style="width:640px;max-width:100%;height:420px;border:1px solid #ccc;'
            f'cursor:grab;touch-action:none" aria-label="{html.escape(data["problem"])}: the clouds in 3-D"></canvas>'
            f'<div class="view3d-legend">{legend}</div>'
            f'<p class="view3d-fallback" hidden>This browser draws no WebGL; here is {fallback}.</p>'
            f"<noscript><p>The 3-D view needs JavaScript; see {fallback}.</p></noscript>"
            f'<script type="application/json" class="view3d-data">{_json(data)}</script></div>')


def _library() -> str:
    assets = resources.files("regpipe.bench") / "assets"
    code, licence, name = LIBRARY
    notice = (assets / licence).read_text(encoding="utf-8").strip()
    library = (assets / code).read_text(encoding="utf-8")
    if "</script" in library.lower():  # it would end the page's <script> early: a new version needs escaping
        raise ValueError(f"{code} holds '</script': it cannot be inlined as it is")
    return f"/* {name}, inlined by regpipe for the 3-D view.\n{notice}\n*/\n{library}"


def section(records: list[RunRecord], best: dict[str, dict], figures: Sequence, config, problem_of,
            count: int = POINTS, problems: Sequence[str] | None = None) -> str:
    """The page's "3-D view" section (with the library and glue, once), or "" without a config that still parses or
    any finished trial.  ``best``: report.best_pipelines; ``figures``: the page's (report.Figure: a problem's still
    picture is the one whose file is aligned_<problem>.png); ``problem_of``: report._problem_of."""
    if config is None:
        return ""
    stills = {f.path.stem for f in figures}
    boxes = []
    for problem, trials in choose(records, best, problems).items():
        data = problem_data(problem, trials, config, problem_of, count)
        if data is not None:
            still = f"aligned_{slug(problem)}"
            boxes.append(_box(data, still if still in stills else None))
    if not boxes:
        return ""
    return (f'<h2 id="view3d">3-D view</h2>\n<p>Per problem, its best trial (the best pipeline\'s lowest final '
            "rotation error) and its worst (the highest of its finished trials, any pipeline): the target, and the "
            "source at the start, after the coarse stage where there is one, and after registration; at most "
            f"{count} random points of each cloud, centred on the target and first seen along its thinnest direction, "
            "as the still pictures above. Drag to turn, scroll to zoom, double-click to reset; a legend entry hides "
            f"or shows its cloud.</p>\n{''.join(boxes)}\n<script>{_library()}</script>\n<script>{GLUE}</script>\n")


# The page's side: per .view3d box, parse its JSON, upload the clouds once, draw the chosen trial's visible layers.
# Drag turns (yaw about the screen's vertical, pitch about its horizontal), the wheel zooms, a double-click resets.
# No animation loop: a frame is drawn only after an input.  Without WebGL (or if regl refuses the context) the box
# shows its problem's still picture instead, sharing the figure's image data.
GLUE = """
(function () {
  "use strict";
  var COLOURS = %(colours)s;
  function rgb(hex) {
    return [1, 3, 5].map(function (i) { return parseInt(hex.substr(i, 2), 16) / 255; });
  }
  // the view matrix (column-major): turn by pitch after yaw, scale x and y by the zoom (x by the aspect ratio
  // too; at zoom 1 the target's extent fills 90% of the height); z only shrinks into the depth range
  function view(yaw, pitch, zoom, aspect, extent) {
    var cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
    var rows = [[cy, 0, sy], [sp * sy, cp, -sp * cy], [-cp * sy, sp, cp * cy]];  // Rx(pitch) Ry(yaw)
    var fit = 0.9 / extent, scale = [fit * zoom / aspect, fit * zoom, 0.25], m = new Array(16).fill(0);
    for (var r = 0; r < 3; r++) { for (var c = 0; c < 3; c++) { m[c * 4 + r] = rows[r][c] * scale[r]; } }
    m[15] = 1;
    return m;
  }
  function fallback(box) {
    box.querySelector("canvas").hidden = true;
    box.querySelector(".view3d-legend").hidden = true;
    box.querySelector(".view3d-fallback").hidden = false;
    var still = box.dataset.still && document.querySelector('img[alt="' + box.dataset.still + '"]');
    if (still) {
      var copy = document.createElement("img");
      copy.src = still.src;  // the same data: URL string, not another copy in the file
      copy.alt = box.dataset.still + " (still)";
      box.appendChild(copy);
    }
  }
  document.querySelectorAll(".view3d").forEach(function (box) {
    var data = JSON.parse(box.querySelector("script.view3d-data").textContent);
    var canvas = box.querySelector("canvas");
    var gl = canvas.getContext("webgl", {preserveDrawingBuffer: true, antialias: true});
    var regl = null;
    try { regl = gl && createREGL({gl: gl}); } catch (error) { regl = null; }
    if (!regl) { fallback(box); return; }
    var ratio = window.devicePixelRatio || 1;
    canvas.width = Math.round(canvas.clientWidth * ratio);
    canvas.height = Math.round(canvas.clientHeight * ratio);
    var scenes = data.scenes.map(function (s) {
      return {target: regl.buffer(new Float32Array(s.target)), targetCount: s.target.length / 3,
              source: regl.buffer(new Float32Array(s.source)), sourceCount: s.source.length / 3};
    });
    var points = regl({
      vert: "precision mediump float; attribute vec3 position; uniform mat4 stage, view; uniform float size;" +
            "void main() { vec4 p = view * stage * vec4(position, 1.0);" +
            "  gl_Position = vec4(p.xy, -p.z, 1.0); gl_PointSize = size; }",  // nearer: larger z
      frag: "precision mediump float; uniform vec3 colour; void main() { gl_FragColor = vec4(colour, 1.0); }",
      attributes: {position: regl.prop("buffer")},
      uniforms: {stage: regl.prop("stage"), view: regl.prop("view"), colour: regl.prop("colour"),
                 size: 2 * ratio},
      count: regl.prop("count"),
      primitive: "points"
    });
    var identity = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
    var state = {view: 0, yaw: 0, pitch: 0, zoom: 1}, draws = 0;
    var legend = {};
    box.querySelectorAll(".view3d-legend label").forEach(function (label) {
      legend[label.dataset.layer] = label;
      label.querySelector("input").addEventListener("change", draw);
    });
    function draw() {
      var chosen = data.views[state.view], s = scenes[chosen.scene], extent = data.scenes[chosen.scene].extent;
      var v = view(state.yaw, state.pitch, state.zoom, canvas.width / canvas.height, extent);
      legend.coarse.hidden = !chosen.stages.coarse;  // only a trial with a coarse stage has that layer
      regl.poll();
      regl.clear({color: [1, 1, 1, 1], depth: 1});
      Object.keys(COLOURS).forEach(function (layer) {
        var shown = legend[layer].querySelector("input").checked;
        if (!shown || (layer !== "target" && !chosen.stages[layer])) { return; }
        var target = layer === "target";
        points({buffer: target ? s.target : s.source, count: target ? s.targetCount : s.sourceCount,
                stage: target ? identity : chosen.stages[layer], view: v, colour: rgb(COLOURS[layer])});
      });
      canvas.dataset.draws = String(++draws);  // for tests: how many frames so far
    }
    box.querySelectorAll("input[type=radio]").forEach(function (radio) {
      radio.addEventListener("change", function () { state.view = Number(radio.value); draw(); });
    });
    var last = null;
    canvas.addEventListener("pointerdown", function (e) {
      last = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); canvas.style.cursor = "grabbing";
    });
    canvas.addEventListener("pointermove", function (e) {
      if (!last) { return; }
      state.yaw += (e.clientX - last[0]) * 0.01;
      state.pitch = Math.max(-Math.PI / 2, Math.min(Math.PI / 2, state.pitch + (e.clientY - last[1]) * 0.01));
      last = [e.clientX, e.clientY];
      draw();
    });
    function release() { last = null; canvas.style.cursor = "grab"; }
    canvas.addEventListener("pointerup", release);
    canvas.addEventListener("pointercancel", release);
    canvas.addEventListener("wheel", function (e) {
      e.preventDefault();  // zoom the view, not scroll the page
      state.zoom = Math.max(0.2, Math.min(50, state.zoom * Math.exp(-e.deltaY * 0.0015)));
      draw();
    }, {passive: false});
    canvas.addEventListener("dblclick", function () { state.yaw = state.pitch = 0; state.zoom = 1; draw(); });
    draw();
  });
})();
""".replace("%(colours)s", json.dumps(LAYERS))
