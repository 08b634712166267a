"""Out-of-the-box accuracy and time on real scans: regpipe with no parameters against Open3D's and small_gicp's
documented defaults, and against both libraries tuned by hand per case, in one process.

    python benchmarks/defaults_real.py [--only CASES] [--repeats N] [--json OUT] [--data DIR]
                                       [--libraries regpipe,open3d,small_gicp] [--separate]
    REGPIPE_DATA_DIR=/work/shared/data/stanford python benchmarks/defaults_real.py --json defaults_real.json

``--libraries`` measures only those libraries' contenders in this process (the others are not even imported);
``--separate`` then reruns the script once per case and library, each in a fresh process of its own (for each
case the libraries in turn, so the processes a ratio compares ran seconds apart), and prints both
times side by side with regpipe ``Pipeline()`` over Open3D's point-to-plane measured both ways: the check that
libraries sharing a process do not slow each other down (their thread pools).

DIR (default: $REGPIPE_REAL_DATA, else the repository's sibling ../shared/data/real) holds the files of its README.md.
Cases (``--only``, a comma list of these names or prefixes of them, e.g. ``--only 3dmatch,bunny``):

- ``3dmatch``: 3DMatch 7-scenes-redkitchen fragment 4 -> fragment 0 (313,395 -> 258,342 points), truth gt.log's
  record "0 4" (it maps fragment 4 into fragment 0's frame); every fine contender starts from regpipe's coarse
  estimate (``fpfh-gnc`` with its defaults, as ``regpipe run --coarse fpfh-gnc``), computed once.
- ``3dmatch-random``: the same pair with the source turned by a random rotation of 60-180 degrees about its
  centroid (seed ``SEED``): regpipe runs ``Pipeline(coarse="fpfh-gnc", ...)``; Open3D starts from its FPFH +
  RANSAC with the settings of its global registration tutorial (voxel 0.05, normals radius 2 voxels / 30
  neighbours, FPFH radius 5 voxels / 100 neighbours, mutual filter, distance 1.5 voxels, point-to-point without
  scaling, 3 points a sample, edge-length 0.9 and distance checkers, RANSACConvergenceCriteria(100000, 0.999);
  computed once, Open3D's RNG seeded); small_gicp has no global stage and starts from regpipe's coarse estimate
  (that of the ``Pipeline(coarse="fpfh-gnc")`` row).  "coarse s" is the coarse stage's time; "s" is the fine one's.
- ``pcl-bunny``: PCL's bun0.pcd -> bun4.pcd (397 -> 361 points), from the identity; reference T_bun4_bun0_pcl.txt
  (PCL's registration-test pose, which maps bun0 into bun4: checked against the clouds; 0.8 deg from bun.conf).
- ``lpm``: libpointmatcher's outdoor scan cloud.00001.vtk -> cloud.00000.vtk, from the identity; reference
  icp_data_defaultIdentityDataPointsFilter.ref_trans (libpointmatcher's default ICP chain: a regression reference,
  not ground truth; the spread of the other ref_trans files is printed with the case).
- ``bunny-bun045-bun000``, ``bunny-ear_back-bun180``, ``bunny-bun315-bun270``: Stanford Bunny range scans in their
  raw scanner frames, from the identity (34, 45 and 45 degrees away), truth from bun.conf
  (regpipe.datasets.ground_truth).
- ``dragon``: the full Stanford Dragon (437,645 points) against a copy of itself moved by 15 degrees and 2% of the
  diagonal (benchmarks/icp_dragon.py's ``problem``), from the identity; needs REGPIPE_DATA_DIR (else skipped, with
  a note).
- ``lidar-raw``, ``lidar-voxel``: benchmarks/lidar_rings.py's synthetic VLP-16 pair (1.5 m forward, 4 degrees yaw,
  1 cm range noise, seed 0), raw and through regpipe's ``voxel(size=0.25)``, from the identity.

Contenders:

- regpipe with the tuned rows' voxel and nothing else: ``Pipeline(sampler="voxel(size=VOXEL)")`` (the rest from the
  data), the row to hold against the tuned Open3D ones.
- regpipe with no parameters: ``Pipeline()`` (icp-plane, the default), and ``Pipeline(registrar="icp")`` and
  ``Pipeline(registrar="gicp")``, no parameter of theirs given, each ``.run(source_points, target_points,
  initial=...)``: whatever regpipe's defaults are when this runs is what is measured.  Time: the wall time of that
  call (the input checks, sampling, index build, the data's scale, normals, registration and the estimate's score)
  less the coarse stage's ``coarse_s``; the numba warm-up (``pipeline.warm_up()``) runs before it and is not counted.
- Open3D "documented defaults" (Open3D 0.20, o3d.pipelines.registration): ``registration_icp`` and
  ``registration_generalized_icp`` have no default distance, so the ICP tutorial's ``threshold = 0.02``
  (docs/jupyter/pipelines/icp_registration.ipynb: "threshold = 0.02", point-to-point then point-to-plane with
  ``TransformationEstimationPointToPlane()``) in target units; everything else the API's defaults
  (ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30), GICP epsilon 1e-3, no
  downsampling).  Point-to-plane needs target normals, so ``target.estimate_normals()`` with its default
  ``KDTreeSearchParamKNN()`` (30 neighbours), inside the time; GICP estimates its covariances itself.
- small_gicp "defaults": ``small_gicp.align(target, source, init_T_target_source=start, registration_type=T)``
  for T in GICP (its default) and PLANE_ICP, nothing else given: downsampling_resolution 0.25,
  max_correspondence_distance 1.0, max_iterations 20, num_threads 1 (its signature's defaults).
- Tuned by hand (``TUNED``: a voxel, a correspondence bound and a normal radius per case, from each case's scale,
  spacing and start distance, then checked in a few trial runs against the reference; ``TUNED_ITERATIONS`` and
  ``THREADS`` for all): Open3D point-to-plane and GICP on ``voxel_down_sample(voxel)`` clouds (point-to-plane
  normals: KDTreeSearchParamHybrid(normal_radius, 30), the tutorials' form, radius 2 voxels but on the PCL bunny),
  small_gicp GICP and PLANE_ICP with ``downsampling_resolution=voxel``, ``max_correspondence_distance=bound``.

Every contender runs once, untimed, on the voxelised LiDAR pair before anything is timed (imports, thread pools,
numba compilation and Open3D's first calls are not in any time).  Times are wall seconds from the numpy points to
the estimate (conversion to each library's cloud included), the median of ``--repeats`` runs (in rounds: every
contender once per round, in turn); errors are those of
the first run: ``regpipe.metrics.pose_error`` against the case's reference (rotation error in degrees; translation
error where the estimate puts the source centroid, in target units: metres for every case here).  References with
a rotation block orthonormal only to ~1e-6 are projected onto SO(3) first (``orthonormal``).
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import functools
import glob
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's regpipe, whatever is installed
sys.path.insert(0, str(ROOT / "benchmarks"))

import lidar_rings
from icp_dragon import problem as dragon_problem

import regpipe
from regpipe.datasets import layouts
from regpipe.errors import InputError
from regpipe.metrics import pose_error

SEED = 7
TUTORIAL_THRESHOLD = 0.02  # Open3D's ICP tutorial
TUNED_ITERATIONS = 100
THREADS = os.cpu_count() or 1
#: case -> voxel, correspondence bound and (Open3D point-to-plane) normal radius, in target units (metres), chosen
#: by hand from each case's scale, point spacing and start distance, then checked in a few trial runs.
TUNED = {
    "3dmatch": {"voxel": 0.05, "bound": 0.10, "normal_radius": 0.10},  # RGB-D fusion, 6 mm spacing, 4.5 m across
    "3dmatch-random": {"voxel": 0.05, "bound": 0.10, "normal_radius": 0.10},
    "pcl-bunny": {"voxel": 0.003, "bound": 0.02, "normal_radius": 0.015},  # 397 points ~6 mm apart: all kept
    "lpm": {"voxel": 0.2, "bound": 0.5, "normal_radius": 0.4},  # outdoor, 0.13 m median spacing, 183 m across
    "bunny": {"voxel": 0.002, "bound": 0.01, "normal_radius": 0.004},  # range scans, 0.6 mm spacing, 15 cm object
    "dragon": {"voxel": 0.002, "bound": 0.03, "normal_radius": 0.004},  # 27 cm across, moved up to ~3 cm
    "lidar-raw": {"voxel": 0.5, "bound": 1.0, "normal_radius": 1.0},  # street scene, 1.5 m between the poses
    "lidar-voxel": {"voxel": 0.5, "bound": 1.0, "normal_radius": 1.0},
}
BUNNY_PAIRS = (("bun045", "bun000"), ("ear_back", "bun180"), ("bun315", "bun270"))
LIBRARIES = ("regpipe", "open3d", "small_gicp")


def load_open3d():
    try:
        import open3d
    except Exception:  # libusb-1.0 missing: the regpipe-open3d plugin's loader preloads libusb-package's copy
        sys.path.insert(0, str(ROOT / "plugins" / "regpipe-open3d"))
        from regpipe_open3d._library import o3d as loader

        open3d = loader()
    open3d.utility.set_verbosity_level(open3d.utility.VerbosityLevel.Error)
    return open3d


o3d = small_gicp = None  # loaded in main(), only for the libraries measured (--libraries)


@dataclass
class Case:
    name: str
    source: regpipe.PointCloud
    target: regpipe.PointCloud
    reference: regpipe.RigidTransform
    initial: regpipe.RigidTransform
    start: str  # how the fine stage starts: "identity", "regpipe coarse", "coarse stage"
    coarse: bool = False  # each contender brings a coarse stage
    notes: list[str] = field(default_factory=list)

    @property
    def tuned(self) -> dict:
        return TUNED[self.name] if self.name in TUNED else TUNED[self.name.split("-")[0]]


def orthonormal(transform: regpipe.RigidTransform) -> regpipe.RigidTransform:
    """The nearest proper rigid motion (a rotation block orthonormal to rounding, not just within 1e-6)."""
    matrix = np.array(transform.matrix)
    u, _, vt = np.linalg.svd(matrix[:3, :3])
    matrix[:3, :3] = u @ vt
    return regpipe.RigidTransform(matrix)


def errors(estimate: regpipe.RigidTransform, case: Case) -> tuple[float, float]:
    error = pose_error(estimate, case.reference, case.target.diagonal, case.source.points.mean(axis=0))
    return error.rotation_deg, error.translation


# --------------------------------------------------------------------------- cases


@functools.cache
def fragments(data: Path):
    folder = data / "3dmatch-redkitchen"
    record = next(r for r in layouts.read_log(folder / "gt.log") if (r.i, r.j) == (0, 4))
    truth, _ = regpipe.RigidTransform.from_published(record.matrix)
    return regpipe.read_cloud(folder / "cloud_bin_4.ply"), regpipe.read_cloud(folder / "cloud_bin_0.ply"), truth


def case_3dmatch(data: Path) -> Case:
    source, target, truth = fragments(data)
    coarse = regpipe.create("registrar", "fpfh-gnc")
    coarse.warm_up()
    start = time.perf_counter()
    result = coarse.register(source, target, regpipe.RigidTransform.identity(), None)
    seconds = time.perf_counter() - start
    case = Case("3dmatch", source, target, orthonormal(truth), result.transform, "regpipe fpfh-gnc")
    rot, trans = errors(result.transform, case)
    case.notes.append(f"start: regpipe fpfh-gnc (defaults) estimate, {rot:.3f} deg / {trans:.4f} m from gt.log, "
                      f"{seconds:.2f} s, {result.stop_reason}")
    return case


def case_3dmatch_random(data: Path) -> Case:
    source, target, truth = fragments(data)
    rng = np.random.default_rng(SEED)
    angle, axis = rng.uniform(60.0, 180.0), rng.normal(size=3)
    centre = source.points.mean(axis=0)
    rotation = regpipe.RigidTransform.from_rotvec(np.deg2rad(angle) * axis / np.linalg.norm(axis))
    turn = regpipe.RigidTransform.from_rotation_translation(rotation.rotation, centre - rotation.rotation @ centre)
    case = Case("3dmatch-random", source.transformed(turn), target, orthonormal(truth @ turn.inverse()),
                regpipe.RigidTransform.identity(), "coarse stage", coarse=True)
    rot, _ = errors(case.initial, case)
    case.notes.append(f"source turned by {angle:.1f} deg about its centroid (seed {SEED}); identity is {rot:.1f} deg "
                      "from the truth")
    return case


def case_pcl(data: Path) -> Case:
    folder = data / "pcl-bunny"
    reference, _ = regpipe.transform.read_published(folder / "T_bun4_bun0_pcl.txt")
    return Case("pcl-bunny", regpipe.read_cloud(folder / "bun0.pcd"), regpipe.read_cloud(folder / "bun4.pcd"),
                orthonormal(reference), regpipe.RigidTransform.identity(), "identity",
                notes=["reference: PCL's registration-test pose (an estimate, 0.8 deg from bun.conf)"])


def case_lpm(data: Path) -> Case:
    folder = data / "libpointmatcher-scans"
    chosen = folder / "icp_data_defaultIdentityDataPointsFilter.ref_trans"
    reference = orthonormal(regpipe.transform.read_published(chosen)[0])
    spread, refused = [], []
    for path in sorted(glob.glob(str(folder / "icp_data_*.ref_trans"))):
        try:
            other = orthonormal(regpipe.transform.read_published(path)[0])
        except InputError:
            refused.append(Path(path).name)
            continue
        spread.append((regpipe.metrics.rotation_error_deg(other, reference),
                       float(np.linalg.norm(other.translation - reference.translation))))
    case = Case("lpm", regpipe.read_cloud(folder / "cloud.00001.vtk"), regpipe.read_cloud(folder / "cloud.00000.vtk"),
                reference, regpipe.RigidTransform.identity(), "identity")
    case.notes.append(f"reference: {chosen.name} (libpointmatcher's default chain; a regression reference, not truth); "
                      f"the {len(spread)} rigid ref_trans files lie within {max(s[0] for s in spread):.2f} deg and "
                      f"{max(s[1] for s in spread):.3f} m of it ({', '.join(refused) or 'none'} refused: not rigid)")
    return case


def case_bunny(pair) -> Case:
    source, target = pair
    names = [f"stanford-bunny-scans/{n}" for n in pair]
    return Case(f"bunny-{source}-{target}", regpipe.datasets.load(names[0]), regpipe.datasets.load(names[1]),
                regpipe.datasets.ground_truth(*names), regpipe.RigidTransform.identity(), "identity")


def case_dragon() -> Case:
    cloud = regpipe.datasets.load("stanford-dragon")
    truth, target = dragon_problem(cloud)
    return Case("dragon", cloud, target, truth, regpipe.RigidTransform.identity(), "identity")


def case_lidar(voxel: bool) -> Case:
    source, target, truth = lidar_rings.pair(seed=0, forward=1.5, yaw_deg=4.0, range_noise=0.01)
    if voxel:
        source, target = lidar_rings.voxelised(source, target, 0.25)
    return Case("lidar-voxel" if voxel else "lidar-raw", source, target, truth, regpipe.RigidTransform.identity(),
                "identity", notes=["synthetic VLP-16 pair, benchmarks/lidar_rings.py (seed 0)"])


def builders(data: Path) -> dict:
    out = {"3dmatch": lambda: case_3dmatch(data), "3dmatch-random": lambda: case_3dmatch_random(data),
           "pcl-bunny": lambda: case_pcl(data), "lpm": lambda: case_lpm(data)}
    for pair in BUNNY_PAIRS:
        out[f"bunny-{pair[0]}-{pair[1]}"] = functools.partial(case_bunny, pair)
    out["dragon"] = case_dragon
    out["lidar-raw"], out["lidar-voxel"] = (lambda: case_lidar(False)), (lambda: case_lidar(True))
    return out


# --------------------------------------------------------------------------- contenders
# Each returns (estimate, notes) and is timed around the call; a coarse case hands each its start (see run_case).


def selected(available: dict, only: str | None) -> tuple[list, list]:
    """(the case names ``only`` picks, a comma list of names or prefixes, in ``available``'s order; the words of it
    that name no case).  The Dragon is left out, with a note, when REGPIPE_DATA_DIR is unset."""
    wanted, unknown = list(available), []
    if only:
        asked = [w.strip() for w in only.split(",") if w.strip()]
        wanted = [n for n in available if any(n == a or n.startswith(a + "-") for a in asked)]
        unknown = [a for a in asked if not any(n == a or n.startswith(a + "-") for n in available)]
    if "dragon" in wanted and not os.environ.get("REGPIPE_DATA_DIR"):
        print("note: dragon skipped: REGPIPE_DATA_DIR is unset (point it at the Stanford models' folder)\n")
        wanted.remove("dragon")
    return wanted, unknown


def default_data() -> Path:
    """The folder of the files other projects publish: $REGPIPE_REAL_DATA, else the repository's sibling
    ../shared/data/real."""
    return Path(os.environ.get("REGPIPE_REAL_DATA") or ROOT.parent / "shared" / "data" / "real")


def add_case_options(parser, only: str | None) -> None:
    """``--only`` (default ``only``) and ``--data``, as every script over these cases takes them."""
    parser.add_argument("--only", default=only, help="comma list of case names or prefixes ('bunny', 'lidar', "
                                                     f"'3dmatch'){f'; default {only}' if only else ''}")
    parser.add_argument("--data", type=Path, default=default_data())


def asked_cases(parser, args) -> tuple[dict, list]:
    """(every case's builder, the names ``--only`` picks): a usage error for a word that names no case."""
    available = builders(args.data)
    wanted, unknown = selected(available, args.only)
    if unknown:
        parser.error(f"unknown case(s) {unknown}; known: {', '.join(available)}")
    return available, wanted


def fine_starts(available: dict, names: list):
    """The cases ``names`` picks that give a fine stage its start (the identity or regpipe's coarse estimate), built
    one at a time; those where each contender brings its own coarse stage (3dmatch-random) are left out."""
    for name in names:
        case = available[name]()
        if not case.coarse:
            yield name, case


def regpipe_run(kwargs: dict, voxelised: bool = False):
    def run(case: Case, start, shared: dict):
        sampler = {"sampler": f"voxel(size={case.tuned['voxel']!r})"} if voxelised else {}
        pipeline = regpipe.Pipeline(**kwargs, **sampler, **({"coarse": "fpfh-gnc"} if case.coarse else {}))
        pipeline.warm_up()  # compiles nothing after the warm-up pass; never inside the time
        began = time.perf_counter()  # the whole call: input checks, sampling, ..., registration and its score
        report = pipeline.run(case.source.points, case.target.points, initial=start)
        timings = report.timings
        extra = {"seconds": time.perf_counter() - began - (timings.coarse_s or 0.0), "coarse_s": timings.coarse_s,
                 "warmup_s": timings.warmup_s}
        note = f"{report.result.iterations} it, {report.result.stop_reason}"
        if report.coarse is not None:
            shared.setdefault("regpipe_coarse", (report.coarse.transform, timings.coarse_s))
            note += f"; coarse {errors(report.coarse.transform, case)[0]:.2f} deg"
        return report.result.transform, note, extra
    return run


def o3d_cloud(points: np.ndarray):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=np.float64)))


def open3d_run(method: str, tuned: bool):
    def run(case: Case, start, shared: dict):
        registration = o3d.pipelines.registration
        source, target = o3d_cloud(case.source.points), o3d_cloud(case.target.points)
        init = np.array(start.matrix)
        if tuned:
            voxel, bound = case.tuned["voxel"], case.tuned["bound"]
            source, target = source.voxel_down_sample(voxel), target.voxel_down_sample(voxel)
            criteria = registration.ICPConvergenceCriteria(max_iteration=TUNED_ITERATIONS)
            if method == "plane":
                radius = case.tuned["normal_radius"]
                target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
        else:
            bound, criteria = TUTORIAL_THRESHOLD, registration.ICPConvergenceCriteria()
            if method == "plane":
                target.estimate_normals()  # KDTreeSearchParamKNN(): 30 neighbours
        if method == "gicp":
            result = registration.registration_generalized_icp(
                source, target, bound, init, registration.TransformationEstimationForGeneralizedICP(), criteria)
        else:
            estimation = (registration.TransformationEstimationPointToPlane() if method == "plane"
                          else registration.TransformationEstimationPointToPoint())
            result = registration.registration_icp(source, target, bound, init, estimation, criteria)
        note = f"fitness {result.fitness:.2f}" + (f", {len(source.points)}/{len(target.points)} pts" if tuned else "")
        return regpipe.RigidTransform.from_published(np.asarray(result.transformation))[0], note, {}
    return run


def small_gicp_run(kind: str, tuned: bool):
    def run(case: Case, start, shared: dict):
        given = {}
        if tuned:
            voxel, bound = case.tuned["voxel"], case.tuned["bound"]
            given = {"downsampling_resolution": voxel, "max_correspondence_distance": bound,
                     "max_iterations": TUNED_ITERATIONS, "num_threads": THREADS}
        result = small_gicp.align(np.asarray(case.target.points), np.asarray(case.source.points),
                                  init_T_target_source=np.array(start.matrix), registration_type=kind, **given)
        note = f"{result.iterations} it, {result.num_inliers} inliers" + ("" if result.converged else ", not converged")
        return regpipe.RigidTransform.from_published(np.asarray(result.T_target_source))[0], note, {}
    return run


CONTENDERS = {
    "regpipe icp": ("regpipe", regpipe_run({"registrar": "icp"})),
    "regpipe Pipeline() [icp-plane]": ("regpipe", regpipe_run({})),
    "regpipe gicp": ("regpipe", regpipe_run({"registrar": "gicp"})),
    "Open3D p2p default": ("open3d", open3d_run("point", False)),
    "Open3D p2l default": ("open3d", open3d_run("plane", False)),
    "Open3D GICP default": ("open3d", open3d_run("gicp", False)),
    "small_gicp GICP default": ("small_gicp", small_gicp_run("GICP", False)),
    "small_gicp PLANE_ICP default": ("small_gicp", small_gicp_run("PLANE_ICP", False)),
    "regpipe Pipeline(sampler=voxel) [tuned voxel]": ("regpipe", regpipe_run({}, voxelised=True)),
    "Open3D p2l tuned": ("open3d", open3d_run("plane", True)),
    "Open3D GICP tuned": ("open3d", open3d_run("gicp", True)),
    "small_gicp GICP tuned": ("small_gicp", small_gicp_run("GICP", True)),
    "small_gicp PLANE_ICP tuned": ("small_gicp", small_gicp_run("PLANE_ICP", True)),
}


def open3d_ransac(case: Case, voxel: float = 0.05):
    """Open3D's global registration tutorial, as written (voxel 0.05 on its 3DMatch-like demo fragments)."""
    registration = o3d.pipelines.registration
    o3d.utility.random.seed(SEED)
    start = time.perf_counter()
    prepared = []
    for cloud in (case.source, case.target):
        down = o3d_cloud(cloud.points).voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        features = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
        fpfh = registration.compute_fpfh_feature(down, features)
        prepared.append((down, fpfh))
    (a, fa), (b, fb) = prepared
    distance = 1.5 * voxel
    result = registration.registration_ransac_based_on_feature_matching(
        a, b, fa, fb, True, distance, registration.TransformationEstimationPointToPoint(False), 3,
        [registration.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         registration.CorrespondenceCheckerBasedOnDistance(distance)],
        registration.RANSACConvergenceCriteria(100000, 0.999))
    return regpipe.RigidTransform.from_published(np.asarray(result.transformation))[0], time.perf_counter() - start


def start_for(library: str, case: Case, shared: dict):
    """(start transform, coarse seconds) of a contender: the case's start, or for a coarse case its library's."""
    if not case.coarse:
        return case.initial, None
    if library == "regpipe":
        return case.initial, None  # the pipeline's own coarse stage
    if library == "open3d":
        if "open3d_coarse" not in shared:
            shared["open3d_coarse"] = open3d_ransac(case)
        return shared["open3d_coarse"]
    if "regpipe_coarse" not in shared:  # small_gicp measured without regpipe's rows (--libraries): untimed
        report = regpipe.Pipeline(coarse="fpfh-gnc").run(case.source, case.target, initial=case.initial)
        shared["regpipe_coarse"] = (report.coarse.transform, report.timings.coarse_s)
    return shared["regpipe_coarse"]  # small_gicp: regpipe's estimate (the regpipe rows run first)


def run_case(case: Case, repeats: int, rows: list, timed: bool = True, libraries=LIBRARIES) -> None:
    """Every contender on ``case``, the repeats in rounds (each round runs every contender once, in turn), so load
    that drifts during the case falls on all of them alike."""
    shared: dict = {}
    runs = []  # (row, contender, start, seconds, first answer) of each contender still running
    for name, (library, contender) in CONTENDERS.items():
        if library not in libraries:
            continue
        row = {"case": case.name, "contender": name, "start": case.start if not case.coarse else
               {"regpipe": "fpfh-gnc", "open3d": "Open3D RANSAC", "small_gicp": "regpipe fpfh-gnc"}[library]}
        rows.append(row)
        try:
            start, coarse_s = start_for(library, case, shared)
        except Exception as exc:  # a contender that refuses or fails is a row too
            failed(row, exc)
            continue
        row["coarse_s"] = coarse_s
        runs.append([row, library, contender, start, [], None])
    for _ in range(repeats if timed else 1):
        for run in runs:
            row, library, contender, start, seconds, first = run
            if "notes" in row:  # failed in an earlier round
                continue
            try:
                began = time.perf_counter()
                estimate, note, extra = contender(case, start, shared)
                seconds.append(extra.get("seconds", time.perf_counter() - began))
                run[5] = first or (estimate, note, extra)
            except Exception as exc:
                failed(row, exc)
    for row, library, contender, start, seconds, first in runs:
        if "notes" in row:
            continue
        estimate, note, extra = first
        rot, trans = errors(estimate, case)
        row.update(rotation_deg=rot, translation=trans, seconds=statistics.median(seconds),
                   coarse_s=extra.get("coarse_s", row["coarse_s"]), notes=note, warmup_s=extra.get("warmup_s"))
        if library == "open3d" and case.coarse:
            row["notes"] += f"; RANSAC {errors(start, case)[0]:.2f} deg"
        if library == "regpipe" and row["seconds"] > 60:
            row["notes"] += "; over 60 s"


def failed(row: dict, exc: Exception) -> None:
    row.update(rotation_deg=None, translation=None, seconds=None, coarse_s=None,
               notes=f"failed: {type(exc).__name__}: {' '.join(str(exc).split())[:120]}")


def fmt(value, digits: str) -> str:
    return "-" if value is None else format(value, digits)


def markdown(rows: list) -> str:
    lines = ["| case | contender | start | rot (deg) | trans (m) | s | coarse s | notes |",
             "|---|---|---|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['contender']} | {r['start']} | {fmt(r['rotation_deg'], '.3g')} | "
                     f"{fmt(r['translation'], '.3g')} | {fmt(r['seconds'], '.4g')} | {fmt(r['coarse_s'], '.2f')} | "
                     f"{r['notes']} |")
    return "\n".join(lines)


def separate_rows(argv: list[str], libraries, cases: list[str]) -> list:
    """This script's rows with each library measured in a process of its own (--exactly CASE --libraries L --json),
    one per case and library, the libraries in turn for each case: the processes a ratio compares ran seconds
    apart, not minutes, so a drifting load falls on both alike."""
    import subprocess
    import tempfile

    passed = [a for a in argv if a != "--separate"]
    cut = [i for i, a in enumerate(passed) if a in ("--json", "--libraries", "--only", "--exactly")]
    for i in sorted(cut, reverse=True):
        del passed[i:i + 2]
    rows = []
    for case in cases:
        for library in libraries:
            with tempfile.TemporaryDirectory() as folder:
                out = Path(folder) / "rows.json"
                subprocess.run([sys.executable, __file__, *passed, "--exactly", case, "--libraries", library,
                                "--json", str(out)], check=True, stdout=subprocess.DEVNULL)
                rows += json.loads(out.read_text())["rows"]
    return rows


def comparison(together: list, apart: list) -> str:
    """Seconds in one process and in separate ones, and regpipe Pipeline() / Open3D's point-to-plane both ways."""
    alone = {(r["case"], r["contender"]): r["seconds"] for r in apart}
    lines = ["| case | contender | one process s | separate processes s | separate / one |",
             "|---|---|---:|---:|---:|"]
    for r in together:
        other = alone.get((r["case"], r["contender"]))
        ratio = None if not (r["seconds"] and other) else other / r["seconds"]
        lines.append(f"| {r['case']} | {r['contender']} | {fmt(r['seconds'], '.4g')} | {fmt(other, '.4g')} | "
                     f"{fmt(ratio, '.2f')} |")
    lines += ["", "| case | Pipeline() / Open3D p2l default, one process | separate | Pipeline(sampler=voxel) / "
                  "Open3D p2l tuned, one process | separate |", "|---|---:|---:|---:|---:|"]
    for case in dict.fromkeys(r["case"] for r in together):
        def ratio(rows, ours, against):
            seconds = {r["contender"]: r["seconds"] for r in rows if r["case"] == case}
            mine, theirs = seconds.get(ours), seconds.get(against)
            return None if not (mine and theirs) else mine / theirs
        plain, voxel = "regpipe Pipeline() [icp-plane]", "regpipe Pipeline(sampler=voxel) [tuned voxel]"
        lines.append(f"| {case} | {fmt(ratio(together, plain, 'Open3D p2l default'), '.2f')} | "
                     f"{fmt(ratio(apart, plain, 'Open3D p2l default'), '.2f')} | "
                     f"{fmt(ratio(together, voxel, 'Open3D p2l tuned'), '.2f')} | "
                     f"{fmt(ratio(apart, voxel, 'Open3D p2l tuned'), '.2f')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_case_options(parser, None)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--libraries", default=",".join(LIBRARIES),
                        help="comma list of the libraries to measure in this process (default: all)")
    parser.add_argument("--separate", action="store_true",
                        help="also measure each library in a process of its own, and compare with one process")
    parser.add_argument("--exactly", help=argparse.SUPPRESS)  # one case by its full name (--separate's children)
    args = parser.parse_args(argv)
    began = time.perf_counter()
    available, wanted = asked_cases(parser, args)
    if args.exactly:
        if args.exactly not in available:
            parser.error(f"unknown case {args.exactly!r}; known: {', '.join(available)}")
        wanted = [args.exactly]

    libraries = tuple(name.strip() for name in args.libraries.split(",") if name.strip())
    if set(libraries) - set(LIBRARIES):
        parser.error(f"unknown libraries {sorted(set(libraries) - set(LIBRARIES))}; known: {', '.join(LIBRARIES)}")
    global o3d, small_gicp
    if "open3d" in libraries:
        o3d = load_open3d()
    if "small_gicp" in libraries:
        import small_gicp
    print(f"regpipe {getattr(regpipe, '__version__', '?')} at {Path(regpipe.__file__).parent}, Open3D "
          f"{o3d.__version__ if o3d else '(not loaded)'}, small_gicp{'' if small_gicp else ' (not loaded)'}, "
          f"{THREADS} cores; repeats {args.repeats}; in this process: {', '.join(libraries)}")
    print("tuned (voxel / bound / Open3D normal radius, m): " + "; ".join(
        f"{k} {v['voxel']:g} / {v['bound']:g} / {v['normal_radius']:g}" for k, v in TUNED.items())
          + f"; {TUNED_ITERATIONS} iterations, small_gicp on {THREADS} threads\n")
    warm = time.perf_counter()
    warm_case = case_lidar(True)
    warm_case.coarse = True  # warms the coarse stages too
    warm_case.name = "lidar-voxel"
    run_case(warm_case, 1, [], timed=False, libraries=libraries)
    print(f"warm-up pass (every contender once on the voxelised LiDAR pair, untimed): "
          f"{time.perf_counter() - warm:.1f} s\n")

    rows: list = []
    for name in wanted:
        case = available[name]()
        rot, trans = errors(case.initial, case)
        print(f"- {case.name}: {len(case.source):,} -> {len(case.target):,} points, target diagonal "
              f"{case.target.diagonal:.3f}, start {rot:.2f} deg / {trans:.4f} m from the reference")
        for note in case.notes:
            print(f"  {note}")
        run_case(case, args.repeats, rows, libraries=libraries)
    print()
    print(markdown(rows))
    separate = None
    if args.separate:
        separate = separate_rows(argv or sys.argv[1:], libraries, wanted)
        print("\nThe same contenders, each library in a process of its own (a fresh process per case and library, "
              "the libraries in turn; same repeats):\n")
        print(comparison(rows, separate))
    total = time.perf_counter() - began
    print(f"\nscript wall time {total:.0f} s")
    if args.json:
        out = {"rows": rows, "tuned": TUNED, "wall_s": total}
        if separate is not None:
            out["separate_rows"] = separate
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
