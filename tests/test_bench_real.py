"""Bench problems on real data: a user's pair, a 3DMatch scene, a KITTI sequence, an ETH sequence; their dataset
entries; paths relative to the config's folder; everything checked before any task starts.

Each format is a tiny fixture written here in the publisher's own layout (nothing is downloaded).  The real 3DMatch
pair (``$REGPIPE_REAL_DATA/3dmatch-redkitchen``, default the repository's sibling ``../shared/data/real``) checks the
gt.log convention on the benchmark's own files; its tests skip, saying why, where the data is absent.
"""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from regpipe import DatasetError, PointCloud, RigidTransform, SpecError, datasets
from regpipe.bench.config import FilePair, Synthetic, load_config, parse_config, resolve_path
from regpipe.bench.fingerprint import digest, fingerprints, resolved_spec
from regpipe.bench.problems import make_problem
from regpipe.datasets import layouts
from regpipe.datasets.benchmarks import BENCHMARKS, THREEDMATCH_SCENES
from regpipe.datasets.download import Download, fetch_folder
from regpipe.io import write_ply
from regpipe.metrics import RecallCriterion, overlap
from regpipe.registry import default_registry

REAL = Path(os.environ.get("REGPIPE_REAL_DATA", Path(__file__).resolve().parents[2] / "shared" / "data" / "real"))
KITCHEN = REAL / "3dmatch-redkitchen"
needs_kitchen = pytest.mark.skipif(not (KITCHEN / "gt.log").is_file(),
                                   reason=f"no 3DMatch redkitchen pair at {KITCHEN} (set REGPIPE_REAL_DATA)")
PIPELINE = ('[pipelines.icp]\nsampler = "identity"\n'
            'registrar = "icp(max_iterations=30, max_correspondence_distance=0.5)"\n')


@pytest.fixture(autouse=True)
def isolated(tmp_path, monkeypatch):
    """No test sees the user's cache or data folder (the overlap cache goes to a fresh one)."""
    monkeypatch.setenv("REGPIPE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("REGPIPE_DATA_DIR", raising=False)


def pose(rotvec, translation) -> RigidTransform:
    return RigidTransform.from_rotvec(rotvec, translation)


def printed(matrix: np.ndarray, digits: int = 8) -> str:
    """Rows as published files print them: ``digits`` significant digits, tab-separated (3DMatch's look)."""
    return "\n".join("\t".join(f"{x: .{digits - 1}e}" for x in row) for row in matrix) + "\n"


def surface(n_x: int = 26, n_y: int = 12) -> np.ndarray:
    """A wavy sheet, 1 x 0.45 m: structure enough for ICP, a regular grid so overlaps are exact."""
    x, y = np.meshgrid(np.linspace(0.0, 1.0, n_x), np.linspace(0.0, 0.44, n_y), indexing="ij")
    z = 0.15 * np.sin(4.0 * x) * np.cos(5.0 * y) + 0.1 * x * y
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()])


def write_toml(folder: Path, problems: str, name: str = "bench.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    if not problems.startswith("[[problems]]"):
        problems = f"[[problems]]\n{problems}"
    path.write_text(f"[bench]\ntrials = 1\n\n{problems}\n{PIPELINE}")
    return path


# --------------------------------------------------------------------------- fixtures in the publishers' layouts

#: The fragments' poses (fragment -> scene frame) and which part of the sheet each sees (x ranges).
FRAGMENT_POSES = {0: pose([0.0, 0.0, 0.0], [0, 0, 0]), 1: pose([0.05, -0.08, 0.1], [0.2, -0.1, 0.05]),
                  2: pose([-0.1, 0.04, 0.06], [-0.3, 0.2, 0.1])}
FRAGMENT_X = {0: (0.0, 0.5), 1: (0.3, 1.0), 2: (0.8, 1.0)}
INFO = np.diag([200.0, 200.0, 200.0, 4.0, 4.0, 4.0])


@pytest.fixture
def scene(tmp_path) -> Path:
    """A 3DMatch scene folder: three fragments in their own frames, gt.log (published precision) and gt.info."""
    folder = tmp_path / "data" / "7-scenes-tiny"
    folder.mkdir(parents=True)
    world = surface()
    for n, (low, high) in FRAGMENT_X.items():
        seen = world[(world[:, 0] >= low - 1e-9) & (world[:, 0] <= high + 1e-9)]
        write_ply(folder / f"cloud_bin_{n}.ply", PointCloud(FRAGMENT_POSES[n].inverse().apply(seen)))
    log, info = [], []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        truth = FRAGMENT_POSES[i].inverse() @ FRAGMENT_POSES[j]  # maps fragment j into fragment i's frame
        log.append(f"{i}\t {j}\t 3\t\n" + printed(as_published(truth.matrix), 9))
        if (i, j) != (0, 2):
            info.append(f"{i}\t {j}\t 3\t\n" + printed(INFO * (1 + i + j)))
    (folder / "gt.log").write_text("".join(log))
    (folder / "gt.info").write_text("".join(info))
    return folder


def as_published(matrix: np.ndarray) -> np.ndarray:
    """A pose as 3DMatch's gt.log holds one: its rotation block orthonormal only to about 4e-5."""
    out = matrix.copy()
    out[:3, 0] *= 1.0 + 2e-5
    return out


def fragment_overlap(i: int, j: int) -> float:
    """The overlap of a gt.log pair, measured independently of the problem type: fragment j onto fragment i."""
    world = surface()
    seen = {n: world[(world[:, 0] >= lo - 1e-9) & (world[:, 0] <= hi + 1e-9)] for n, (lo, hi) in FRAGMENT_X.items()}
    return overlap(seen[j], seen[i], RigidTransform.identity())


#: KITTI's own velodyne -> camera rotation (x forward, y left, z up -> x right, y down, z forward) and a lever arm.
TR = np.array([[0.0, -1.0, 0.0, -0.004], [0.0, 0.0, -1.0, -0.076], [1.0, 0.0, 0.0, -0.27], [0, 0, 0, 1.0]])


def camera_pose(k: int) -> RigidTransform:
    """Frame k's left camera -> frame 0's: 4 m forward (camera z) a frame, turning slowly about camera y."""
    return pose([0.0, 0.02 * k, 0.0], [0.1 * k, 0.0, 4.0 * k])


def lidar_pose(k: int) -> RigidTransform:
    tr = RigidTransform(TR)
    return tr.inverse() @ camera_pose(k) @ tr


@pytest.fixture
def sequence(tmp_path) -> Path:
    """A KITTI odometry layout: sequences/07/velodyne/00000N.bin (five frames), calib.txt, poses/07.txt.

    Every frame holds the same world points (the LiDAR frame of frame 0), each in its own frame, so a truth maps
    one frame's points onto the other's exactly (to float32)."""
    root = tmp_path / "kitti" / "dataset"
    folder = root / "sequences" / "07"
    (folder / "velodyne").mkdir(parents=True)
    (root / "poses").mkdir()
    rng = np.random.default_rng(3)
    world = np.column_stack([rng.uniform(-5, 30, 300), rng.uniform(-10, 10, 300), rng.uniform(-1.5, 2, 300)])
    for k in range(5):
        points = lidar_pose(k).inverse().apply(world)
        scan = np.column_stack([points, rng.uniform(0, 1, len(points))]).astype("<f4")  # x y z reflectance
        scan.tofile(folder / "velodyne" / f"{k:06d}.bin")
    # as KITTI prints them: 12 numbers a line, %e (7 significant digits)
    (root / "poses" / "07.txt").write_text("".join(" ".join(f"{x:e}" for x in camera_pose(k).matrix[:3].ravel()) + "\n"
                                                   for k in range(5)))
    (folder / "calib.txt").write_text("P0: 7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0\n"
                                      "Tr: " + " ".join(f"{x:e}" for x in TR[:3].ravel()) + "\n")
    return folder


SCAN_POSES = {0: pose([0.0, 0.0, 0.3], [1.0, 2.0, 0.5]), 1: pose([0.02, 0.0, 0.6], [3.0, 2.5, 0.5]),
              2: pose([0.0, -0.03, 0.9], [5.0, 3.5, 0.6])}


@pytest.fixture
def eth(tmp_path) -> Path:
    """An ETH sequence as the Research Collection's archives hold it (csv_local/Hokuyo_N.csv,
    csv_global/pose_scanner_leica.csv) and a libpointmatcher protocol (reading, reference, iT00..iT33)."""
    folder = tmp_path / "eth" / "tiny_01-Jan-2011"
    (folder / "csv_local").mkdir(parents=True)
    (folder / "csv_global").mkdir()
    rng = np.random.default_rng(5)
    world = rng.uniform([-4, -4, 0], [4, 4, 2.5], size=(250, 3))
    for n, scanner in SCAN_POSES.items():
        local = scanner.inverse().apply(world)
        rows = "".join(f"{1000 + k},{x:.17g},{y:.17g},{z:.17g},{rng.uniform():.3f}\n"
                       for k, (x, y, z) in enumerate(local))
        (folder / "csv_local" / f"Hokuyo_{n}.csv").write_text("timestamp, x, y, z, intensity\n" + rows)
    header = "poseId, timestamp, " + ", ".join(f"T{r}{c}" for r in range(4) for c in range(4))
    (folder / "csv_global" / "pose_scanner_leica.csv").write_text(header + "\n" + "".join(
        f"{n}, {1.3e9 + n:.1f}, " + ", ".join(f"{x:.9g}" for x in p.matrix.ravel()) + "\n"
        for n, p in SCAN_POSES.items()))
    columns = ", ".join(f"iT{r}{c}" for r in range(4) for c in range(4))
    lines = [f"reading, reference, {columns}"]
    for reading, reference in ((1, 0), (2, 1)):
        start = pose([0.0, 0.0, 0.05], [0.2, -0.1, 0.0]) @ eth_truth(reading, reference)  # a perturbed guess
        numbers = ", ".join(f"{x:.9g}" for x in start.matrix.ravel())
        lines.append(f"Hokuyo_{reading}.csv, Hokuyo_{reference}.csv, {numbers}")
    (folder / "tiny_protocol.csv").write_text("\n".join(lines) + "\n")
    return folder


def eth_truth(reading: int, reference: int) -> RigidTransform:
    return SCAN_POSES[reference].inverse() @ SCAN_POSES[reading]


# --------------------------------------------------------------------------- pair


@pytest.fixture
def user_pair(tmp_path) -> Path:
    """Two of a user's files and their ground truth under data/, the config beside data/."""
    data = tmp_path / "project" / "data"
    data.mkdir(parents=True)
    points = surface()
    truth = pose([0.05, 0.1, -0.02], [0.05, -0.02, 0.03])
    write_ply(data / "a.ply", PointCloud(points))
    write_ply(data / "b.ply", PointCloud(truth.apply(points)))
    (data / "T_a_b.txt").write_text(printed(truth.matrix, 5))  # 5 digits: orthonormal to about 1e-5
    return data


def test_a_pair_resolves_its_paths_against_the_configs_folder(user_pair, tmp_path, monkeypatch):
    config_file = write_toml(user_pair.parent, 'name = "mine"\ntype = "pair"\nsource = "data/a.ply"\n'
                                               'target = "data/b.ply"\nground_truth = "data/T_a_b.txt"\n')
    monkeypatch.chdir(tmp_path)  # not the config's folder
    (spec,) = load_config(config_file).problems
    assert isinstance(spec, FilePair) and spec.name == "mine" and spec.source == "data/a.ply"
    assert spec.folder == str(user_pair.parent) and spec.recall is None  # a pair: no criterion unless given
    assert "projected onto SO(3)" in spec.notes and str(user_pair / "T_a_b.txt") in spec.notes
    problem = make_problem(spec, np.random.default_rng(0))
    np.testing.assert_allclose(problem.truth.apply(problem.source.points), problem.target.points, atol=2e-5)
    assert problem.initial_rotation_deg == pytest.approx(problem.truth.angle_deg) and problem.overlap == 1.0
    assert problem.notes == spec.notes


def test_a_pair_list_names_its_pairs_and_takes_a_recall_criterion(user_pair):
    config = parse_config({"problems": [{
        "name": "many", "type": "pair", "recall": {"rotation_deg": 2, "translation": 0.05},
        "pairs": [{"source": "data/a.ply", "target": "data/b.ply", "ground_truth": "data/T_a_b.txt"},
                  {"name": "back", "source": "data/b.ply", "target": "data/a.ply", "initial": "data/T_a_b.txt"}]}],
        "pipelines": {"p": {}}}, folder=user_pair.parent)
    first, second = config.problems
    assert (first.name, second.name) == ("many/0", "many/back")
    assert first.recall == second.recall == RecallCriterion(2.0, 0.05)
    assert second.truth is None and second.initial is not None
    problem = make_problem(second, np.random.default_rng(0))  # no ground truth: no errors, no overlap
    assert problem.truth is None and problem.overlap is None and problem.initial_rotation_deg is None


@pytest.mark.parametrize("table, message", [
    ({"source": "data/a.ply", "target": "data/b.ply", "ground_truth": "data/nope.txt"},
     "problems[0].ground_truth: no such file {data}/nope.txt (relative paths start at the config's folder, {root})"),
    ({"source": "data/a.ply", "target": "data/c.ply"}, "problems[0].target: no such file {data}/c.ply"),
    ({"source": "data/a.ply"}, "problems[0].target: required key is missing (or give pairs = [...])"),
    ({"source": "data/a.ply", "target": "data/b.ply", "pairs": [{"source": "data/a.ply", "target": "data/b.ply"}]},
     "problems[0]: give source and target (one pair) or pairs = [...], not both"),
    ({"pairs": [{"source": "data/a.ply", "target": "data/b.ply", "initial": "data/a.ply"}]},
     "problems[0].pairs[0].initial: {data}/a.ply: not a text file"),
    ({"source": "data/a.ply", "target": "data/b.ply", "recall": {"rotation_deg": 5}},
     "problems[0].recall: give rotation_deg and translation both"),
    ({"source": "data/a.ply", "target": "data/b.ply", "recall": {"translation": -1}},
     "problems[0].recall.translation: must be > 0"),
])
def test_a_pairs_errors_name_the_key(user_pair, table, message):
    root = user_pair.parent
    with pytest.raises(SpecError) as info:
        parse_config({"problems": [{"name": "p", "type": "pair", **table}], "pipelines": {"p": {}}}, folder=root)
    assert str(info.value).startswith(message.format(data=user_pair, root=root)), str(info.value)


def test_a_missing_file_exits_2_before_any_task(user_pair, run_main):
    config_file = write_toml(user_pair.parent, 'name = "mine"\ntype = "pair"\nsource = "data/a.ply"\n'
                                               'target = "data/b.ply"\nground_truth = "data/gone.txt"\n')
    out = user_pair.parent / "out"
    done = run_main("bench", str(config_file), "--out", str(out), "--no-progress")
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr == (f"regpipe: error: {config_file}: problems[0].ground_truth: no such file "
                           f"{user_pair / 'gone.txt'} (relative paths start at the config's folder, "
                           f"{user_pair.parent})\n")
    assert not out.exists()  # nothing started, nothing written


def test_a_synthetic_datasets_relative_path_starts_at_the_configs_folder(user_pair, tmp_path, monkeypatch):
    config_file = write_toml(user_pair.parent, 'name = "copy"\ndataset = "data/a.ply"\n')
    monkeypatch.chdir(tmp_path)
    (spec,) = load_config(config_file).problems
    assert spec == Synthetic(name="copy", dataset="data/a.ply")  # as written; the folder beside it
    assert len(make_problem(spec, np.random.default_rng(0)).source) == len(surface())


# --------------------------------------------------------------------------- 3dmatch


def test_3dmatch_pairs_come_from_gt_log_source_j_target_i(scene):
    config = parse_config({"problems": [{"name": "k", "type": "3dmatch", "path": "data/7-scenes-tiny"}],
                           "pipelines": {"p": {}}}, folder=scene.parents[1])
    assert [s.name for s in config.problems] == ["k/0-1", "k/0-2", "k/1-2"]
    first = config.problems[0]
    assert (first.source, first.target) == ("data/7-scenes-tiny/cloud_bin_1.ply", "data/7-scenes-tiny/cloud_bin_0.ply")
    assert first.recall == RecallCriterion(15.0, 0.3, 0.2)  # 3DMatch's, with its RMSE bound
    assert "gt.log:1: rotation block orthonormal only to" in first.notes  # printed to 8 digits: projected
    for spec in config.problems:
        i, j = map(int, spec.name.split("/")[1].split("-"))
        expected = FRAGMENT_POSES[i].inverse() @ FRAGMENT_POSES[j]
        np.testing.assert_allclose(np.array(spec.truth), expected.matrix, atol=3e-5)  # projected: within the skew
        problem = make_problem(spec, np.random.default_rng(0))
        # the truth maps the source (fragment j) onto the target (fragment i) where they overlap
        assert problem.overlap == pytest.approx(fragment_overlap(i, j))
        assert (problem.information is None) == ((i, j) == (0, 2))
    np.testing.assert_array_equal(make_problem(config.problems[2], np.random.default_rng(0)).information, INFO * 4)


def test_3dmatch_overlap_filter_makes_3dmatch_and_3dlomatch_one_key(scene):
    overlaps = {(i, j): fragment_overlap(i, j) for i, j in ((0, 1), (0, 2), (1, 2))}
    assert overlaps[(0, 2)] == 0.0 and overlaps[(1, 2)] == 1.0 and 0.3 < overlaps[(0, 1)] < 0.6

    def chosen(value):
        table = {"name": "k", "type": "3dmatch", "path": str(scene), "overlap": value}
        return [s.name for s in parse_config({"problems": [table], "pipelines": {"p": {}}}).problems]

    assert chosen(0.3) == [f"k/{i}-{j}" for (i, j), o in overlaps.items() if o >= 0.3] == ["k/0-1", "k/1-2"]
    assert chosen([0.0, 0.3]) == ["k/0-2"]
    with pytest.raises(SpecError, match=r"^problems\[0\]\.overlap: no pair of .*gt\.log overlaps by \[0\.6, 0\.9\] "
                                        r"\(its 3 pairs overlap by 0 to 1\)$"):
        chosen([0.6, 0.9])
    assert len(list((Path(os.environ["REGPIPE_CACHE_DIR"]) / "overlaps").iterdir())) == 3  # measured once, cached


def test_3dmatch_errors_name_the_key(scene):
    def load(**table):
        return parse_config({"problems": [{"name": "k", "type": "3dmatch", "path": str(scene), **table}],
                             "pipelines": {"p": {}}})

    with pytest.raises(SpecError, match=r"^problems\[0\]\.path: no such folder .*/nowhere"):
        load(path=str(scene / "nowhere"))
    (scene / "bad.log").write_text("0 1 3\n1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(SpecError, match=r"^problems\[0\]\.gt_log: .*bad\.log:3: expected 4 numbers, got 3$"):
        load(gt_log="bad.log")
    (scene / "bad.log").write_text("0 1 3\n1 0 0 0\n")
    with pytest.raises(SpecError, match=r"bad\.log:1: record '0 1 3' has 1 of its 4 rows$"):
        load(gt_log="bad.log")
    (scene / "bad.log").write_text("zero one 3\n")
    with pytest.raises(SpecError, match=r"^problems\[0\]\.gt_log: .*bad\.log:1: expected a record header 'i j n'"):
        load(gt_log="bad.log")
    (scene / "scaled.log").write_text("0 1 3\n" + printed(np.diag([1.01, 1.0, 1.0, 1.0])))
    with pytest.raises(SpecError, match=r"^problems\[0\]\.gt_log: .*scaled\.log:1: transform: rotation block is not "
                                        r"orthonormal"):
        load(gt_log="scaled.log")
    (scene / "cloud_bin_2.ply").unlink()
    with pytest.raises(SpecError, match=r"^problems\[0\]\.path: .* has no cloud_bin_2\.ply \(.*gt\.log:6 pairs "
                                        r"fragments 0 and 2\)$"):
        load()
    with pytest.raises(SpecError, match=r"^problems\[0\]\.gt_info: no such file .*/none\.info"):
        load(gt_info="none.info", gt_log="gt.log")


@needs_kitchen
def test_the_real_3dmatch_pair_is_accepted_and_its_truth_maps_source_onto_target():
    """redkitchen's gt.log record "0 4": its pose maps fragment 4 into fragment 0's frame (3DMatch's convention)."""
    config = parse_config({"problems": [{"name": "kitchen", "type": "3dmatch", "path": str(KITCHEN)}],
                           "pipelines": {"p": {}}})
    (spec,) = config.problems
    assert spec.name == "kitchen/0-4"
    assert spec.source.endswith("cloud_bin_4.ply") and spec.target.endswith("cloud_bin_0.ply")
    assert "projected onto SO(3)" in spec.notes  # orthonormal only to 5e-5: refused before the tolerant path
    problem = make_problem(spec, np.random.default_rng(0))
    assert problem.overlap > 0.3  # a 3DMatch pair (the benchmark keeps those above 30%)
    reversed_truth = overlap(problem.source.points, problem.target.points, problem.truth.inverse())
    assert reversed_truth < 0.1  # the other reading of the convention puts the clouds apart
    assert problem.recall == RecallCriterion(15.0, 0.3, 0.2) and problem.information is None  # no gt.info here


# --------------------------------------------------------------------------- kitti


def test_kitti_pairs_by_fcgfs_rule_and_lidar_frame_truths(sequence, tmp_path):
    config = parse_config({"problems": [{"name": "seq", "type": "kitti", "path": "kitti/dataset/sequences/07"}],
                           "pipelines": {"p": {}}}, folder=tmp_path)
    # 4 m a frame: from 0 the first frame more than 10 m away is 3, so 0 pairs with 2 (FCGF's rule takes the frame
    # before it); from 3 none of 4 is that far, nor from 4
    assert [s.name for s in config.problems] == ["seq/0-2"]
    (spec,) = config.problems
    assert (spec.source, spec.target) == ("kitti/dataset/sequences/07/velodyne/000000.bin",
                                          "kitti/dataset/sequences/07/velodyne/000002.bin")
    assert spec.recall == RecallCriterion(5.0, 0.6)
    np.testing.assert_allclose(np.array(spec.truth), (lidar_pose(2).inverse() @ lidar_pose(0)).matrix, atol=1e-5)
    problem = make_problem(spec, np.random.default_rng(0))
    np.testing.assert_allclose(problem.truth.apply(problem.source.points), problem.target.points, atol=1e-4)
    # the camera-frame poses used as they are would not: the conversion with Tr matters
    camera = camera_pose(2).inverse() @ camera_pose(0)
    assert np.abs(camera.apply(problem.source.points) - problem.target.points).max() > 1.0


def test_kitti_stride_exclude_and_errors(sequence, tmp_path):
    def names(**keys):
        table = {"name": "s", "type": "kitti", "path": str(sequence), **keys}
        return [s.name for s in parse_config({"problems": [table], "pipelines": {"p": {}}}).problems]

    assert names(stride=2) == ["s/0-2", "s/2-4"]
    assert names(stride=1, exclude=[[1, 2]]) == ["s/0-1", "s/2-3", "s/3-4"]
    assert names(min_distance_m=5.0) == ["s/0-1", "s/2-3"]  # 4 m a frame: frame 2 is the first past 5 m from 0
    with pytest.raises(SpecError, match=r"^problems\[0\]: no frame pair of .*velodyne \(5 frames\) by "
                                        r"min_distance_m 10$"):
        names(exclude=[[0, 2]])
    with pytest.raises(SpecError, match=r"^problems\[0\]\.calib: no such file .*/calib\.txt"):
        (sequence / "calib.txt").unlink()
        names()


def test_kitti_poses_beside_the_frames_and_too_few_poses(sequence):
    poses = sequence.parents[1] / "poses" / "07.txt"
    lines = poses.read_text().splitlines()
    (sequence / "poses.txt").write_text("\n".join(lines[:3]) + "\n")  # the folder's own poses.txt comes first
    with pytest.raises(SpecError, match=r"^problems\[0\]\.poses: .*poses\.txt has 3 poses, but .* has frame 4$"):
        parse_config({"problems": [{"name": "s", "type": "kitti", "path": str(sequence)}], "pipelines": {"p": {}}})
    (sequence / "poses.txt").unlink()
    poses.unlink()
    with pytest.raises(SpecError, match=r"^problems\[0\]\.poses: no poses file: neither .* give poses = FILE$"):
        parse_config({"problems": [{"name": "s", "type": "kitti", "path": str(sequence)}], "pipelines": {"p": {}}})


def test_fcgf_rule_on_its_own():
    positions = np.column_stack([np.zeros(8), np.zeros(8), [0, 3, 6, 11, 11, 11, 30, 31]]).astype(float)
    # from 0: frame 3 is the first past 10 m -> (0, 2); from 3: frame 6 -> (3, 5); from 6: none -> 7: none
    assert layouts.fcgf_pairs(positions, list(range(8)), 10.0) == [(0, 2), (3, 5)]
    # a window of 3 frames: nothing 10 m away from 0, 1, 2 or 3 within it; from 4, frame 6 is
    assert layouts.fcgf_pairs(positions, list(range(8)), 10.0, window=3) == [(4, 5)]
    # the next frame already that far: no pair with itself (FCGF's loop would make one)
    assert layouts.fcgf_pairs(positions, list(range(8)), 2.0) == [(3, 5)]
    assert layouts.stride_pairs(list(range(8)), 3) == [(0, 3), (3, 6)]


# --------------------------------------------------------------------------- eth


def test_eth_rows_of_the_protocol_with_leica_truths_and_perturbed_starts(eth):
    config = parse_config({"problems": [{"name": "eth", "type": "eth", "path": str(eth),
                                         "protocol": "tiny_protocol.csv"}], "pipelines": {"p": {}}})
    assert [s.name for s in config.problems] == ["eth/0", "eth/1"]
    first = config.problems[0]
    assert (first.source, first.target) == (f"{eth}/csv_local/Hokuyo_1.csv", f"{eth}/csv_local/Hokuyo_0.csv")
    assert first.recall == RecallCriterion(2.0, 0.3)  # BUFFER's ETH criterion
    for spec, (reading, reference) in zip(config.problems, ((1, 0), (2, 1))):
        np.testing.assert_allclose(np.array(spec.truth), eth_truth(reading, reference).matrix, atol=1e-7)
        problem = make_problem(spec, np.random.default_rng(0))
        np.testing.assert_allclose(problem.truth.apply(problem.source.points), problem.target.points, atol=1e-6)
        start = pose([0.0, 0.0, 0.05], [0.2, -0.1, 0.0]) @ eth_truth(reading, reference)
        np.testing.assert_allclose(problem.initial.matrix, start.matrix, atol=1e-7)
        assert problem.initial_rotation_deg == pytest.approx(np.degrees(0.05), abs=1e-4)


def test_eth_ground_truth_columns_win_and_errors(eth):
    protocol = eth / "tiny_protocol.csv"
    header, *rows = protocol.read_text().splitlines()
    truth = pose([0.0, 0.0, 0.1], [1.0, 0.0, 0.0])
    gt = ", ".join(f"gT{r}{c}" for r in range(4) for c in range(4))
    with_truth = [f"{header}, {gt}"] + [row + ", " + ", ".join(f"{x:.17g}" for x in truth.matrix.ravel())
                                        for row in rows]
    (eth / "gt_protocol.csv").write_text("\n".join(with_truth) + "\n")
    (eth / "csv_global" / "pose_scanner_leica.csv").unlink()  # not needed: the protocol has the truths
    config = parse_config({"problems": [{"name": "e", "type": "eth", "path": str(eth), "protocol": "gt_protocol.csv"}],
                           "pipelines": {"p": {}}})
    np.testing.assert_allclose(np.array(config.problems[0].truth), truth.matrix, atol=1e-12)
    with pytest.raises(SpecError, match=r"^problems\[0\]\.poses: the protocol has no ground truth \(gT columns\)"):
        parse_config({"problems": [{"name": "e", "type": "eth", "path": str(eth), "protocol": "tiny_protocol.csv"}],
                      "pipelines": {"p": {}}})
    (eth / "csv_local" / "Hokuyo_2.csv").unlink()
    with pytest.raises(SpecError, match=r"^problems\[0\]\.protocol: .*gt_protocol\.csv:3: reading Hokuyo_2\.csv: "
                                        r"no such file in "):
        parse_config({"problems": [{"name": "e", "type": "eth", "path": str(eth), "protocol": "gt_protocol.csv"}],
                      "pipelines": {"p": {}}})
    (eth / "odd.csv").write_text("source, target\na, b\n")
    with pytest.raises(SpecError, match=r"^problems\[0\]\.protocol: .*odd\.csv: header has no column 'reading'"):
        parse_config({"problems": [{"name": "e", "type": "eth", "path": str(eth), "protocol": "odd.csv"}],
                      "pipelines": {"p": {}}})


# --------------------------------------------------------------------------- dataset entries and dataset: paths


def test_benchmark_entries_are_declared_folders_fetched_only_on_request():
    assert {f"3dmatch/{scene}" for scene in THREEDMATCH_SCENES} <= set(datasets.DATASETS)
    assert {"kitti-odometry", "eth-prbd/apartment", "eth-prbd/evaluations"} <= set(datasets.DATASETS)
    for name, entry in BENCHMARKS.items():
        assert datasets.DATASETS[name] is entry and entry.folder and not entry.bundled
        assert entry.homepage.startswith("https://") and entry.licence and entry.size
        for download in entry.download or ():
            assert download.archive == "zip" and download.member is not None
            # pinned, or saying why it cannot be; a pin comes with the archive's size
            assert (download.archive_sha256 is not None) != (download.unverified is not None)
            assert download.archive_sha256 is None or download.size is not None
        assert datasets.locate(entry) is None  # nothing here: tests never download


def test_dataset_paths_resolve_inside_a_fetched_folder(scene, tmp_path):
    cache = Path(os.environ["REGPIPE_CACHE_DIR"])
    table = {"name": "k", "type": "3dmatch", "path": "dataset:3dmatch/7-scenes-redkitchen"}
    with pytest.raises(SpecError, match=r"^problems\[0\]\.path: dataset '3dmatch/7-scenes-redkitchen' is not on this "
                                        r"machine: .*regpipe datasets fetch 3dmatch/7-scenes-redkitchen`$"):
        parse_config({"problems": [table], "pipelines": {"p": {}}})
    (cache / "3dmatch").mkdir(parents=True)
    scene.rename(cache / "3dmatch" / "7-scenes-redkitchen")  # as `regpipe datasets fetch` leaves it
    config = parse_config({"problems": [table], "pipelines": {"p": {}}})
    assert config.problems[0].source == "dataset:3dmatch/7-scenes-redkitchen/cloud_bin_1.ply"
    assert len(make_problem(config.problems[0], np.random.default_rng(0)).source) > 0
    assert resolve_path("dataset:3dmatch/7-scenes-redkitchen/gt.log") == cache / "3dmatch/7-scenes-redkitchen/gt.log"
    assert resolve_path("dataset:stanford-bunny") == datasets.path("stanford-bunny")
    for text, message in (("dataset:nope/x", "unknown dataset in 'nope/x'"),
                          ("dataset:stanford-bunny/x", "is one file, not a folder"),
                          ("dataset:3dmatch/7-scenes-redkitchen/../../x", "may not leave it")):
        with pytest.raises(SpecError, match=message):
            resolve_path(text, where="w")
    with pytest.raises(DatasetError, match="is a folder"):
        datasets.load("3dmatch/7-scenes-redkitchen")


def zip_of(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def test_a_folder_dataset_is_unpacked_from_its_zips_into_one_folder(tmp_path):
    """The fetch itself, from file:// URLs (no network): each archive's named folder stripped, the folder made whole
    or not at all."""
    (tmp_path / "fragments.zip").write_bytes(zip_of({"scene/cloud_bin_0.ply": b"ply", "scene/sub/a.txt": b"a",
                                                     "other/skip.txt": b"no"}))
    (tmp_path / "evaluation.zip").write_bytes(zip_of({"scene-evaluation/gt.log": b"0 1 2\n"}))
    downloads = (Download((tmp_path / "fragments.zip").as_uri(), archive="zip", member="scene", unverified="test"),
                 Download((tmp_path / "evaluation.zip").as_uri(), archive="zip", member="scene-evaluation",
                          unverified="test"))
    destination = tmp_path / "cache" / "3dmatch" / "scene"
    assert fetch_folder(downloads, destination) == destination
    assert sorted(str(p.relative_to(destination)) for p in destination.rglob("*") if p.is_file()) == [
        "cloud_bin_0.ply", "gt.log", "sub/a.txt"]
    assert sorted(p.name for p in destination.parent.iterdir()) == ["scene"]  # no leftovers
    (tmp_path / "evil.zip").write_bytes(zip_of({"scene/../../escape.txt": b"x"}))
    with pytest.raises(DatasetError, match="points outside the archive"):
        fetch_folder((Download((tmp_path / "evil.zip").as_uri(), archive="zip", member="scene", unverified="t"),),
                     tmp_path / "cache" / "evil")
    with pytest.raises(DatasetError, match=r"downloaded \d+ bytes, expected 3; nothing was cached$"):
        fetch_folder((Download((tmp_path / "evaluation.zip").as_uri(), archive="zip", member="", size=3,
                               unverified="t"),), tmp_path / "cache" / "sized")
    assert not (tmp_path / "cache" / "evil").exists() and not (tmp_path / "cache" / "sized").exists()
    with pytest.raises(ValueError, match="unverified"):
        Download("https://example.org/x.zip", archive="zip", member="")


# --------------------------------------------------------------------------- fingerprints


def test_existing_problem_types_keep_their_fingerprints():
    """The problem part of the fingerprints of the synthetic and scan-pair types, as before real data existed."""
    config = parse_config({"problems": [
        {"name": "syn", "dataset": "stanford-bunny", "rotation_deg": [5, 20], "noise_rel": 0.001},
        {"name": "rel", "dataset": "clouds/my.ply"},
        {"name": "turned", "dataset": "stanford-bunny", "initial_rotation_deg": [0, 90]},
        {"name": "s", "type": "scan-pairs", "pairs": [["bun045", "bun000"]], "init_rotation_deg": 5}],
        "pipelines": {"a": {}}}, folder="/somewhere/else")
    registry = default_registry()
    assert {spec.name: digest(resolved_spec(spec, registry)) for spec in config.problems} == {
        "syn": "37e99cc53a358421", "rel": "0ac381ec099a548d", "turned": "7dc6a5c4ae504cbc",
        "s/bun045-bun000": "ace26283f9e4b22d"}


def test_a_changed_gt_log_entry_changes_its_pairs_fingerprint_only(scene, tmp_path):
    import shutil

    config_file = write_toml(scene.parents[1], 'name = "k"\ntype = "3dmatch"\npath = "data/7-scenes-tiny"\n')
    before = fingerprints(load_config(config_file))
    log = scene / "gt.log"
    lines = log.read_text().splitlines(keepends=True)
    assert lines[5].startswith("0\t 2\t")  # the second record: pair 0-2; its first row's translation moves 1 cm
    row = lines[6].split("\t")
    row[3] = f"{float(row[3]) + 0.01: .8e}"
    lines[6] = "\t".join(row) + "\n"
    log.write_text("".join(lines))
    after = fingerprints(load_config(config_file))
    assert [key for key in before if before[key] != after[key]] == [("k/0-2", "icp")]
    moved = tmp_path / "moved"
    shutil.copytree(scene.parents[1], moved)  # the config moved with its data (new paths, new mtimes)
    assert fingerprints(load_config(moved / "bench.toml")) == after


# --------------------------------------------------------------------------- a sweep


@pytest.mark.slow  # a bench sweep in worker processes
def test_a_sweep_over_every_real_type(scene, sequence, eth, user_pair, tmp_path):
    from regpipe.testing import run_cli

    root = tmp_path
    problems = (f'[[problems]]\nname = "pair"\ntype = "pair"\nsource = "project/data/a.ply"\n'
                f'target = "project/data/b.ply"\nground_truth = "project/data/T_a_b.txt"\n'
                f'recall = {{ rotation_deg = 2, translation = 0.05 }}\n\n'
                f'[[problems]]\nname = "3dm"\ntype = "3dmatch"\npath = "data/7-scenes-tiny"\noverlap = 0.3\n\n'
                f'[[problems]]\nname = "kitti"\ntype = "kitti"\npath = "kitti/dataset/sequences/07"\n\n'
                f'[[problems]]\nname = "eth"\ntype = "eth"\npath = "{eth.relative_to(root)}"\n'
                f'protocol = "tiny_protocol.csv"\n')
    config_file = write_toml(root, problems)
    out = root / "out"
    done = run_cli("bench", str(config_file), "--out", str(out), "--workers", "1", "--no-progress",
                   cwd=user_pair)  # not the config's folder
    assert done.returncode == 0, done.stderr
    import json

    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert sorted(r["problem"] for r in records) == ["3dm/0-1", "3dm/1-2", "eth/0", "eth/1", "kitti/0-2", "pair"]
    assert all(r["status"] == "ok" for r in records), [r["error"] for r in records]
    by_name = {r["problem"]: r for r in records}
    assert all(r["rotation_error_deg"] is not None and r["overlap"] is not None for r in records)  # truths known
    assert by_name["3dm/0-1"]["overlap"] == pytest.approx(fragment_overlap(0, 1))
    # ETH's start is the truth turned 2.9 degrees: ICP lands on it
    assert by_name["eth/0"]["initial_rotation_deg"] == pytest.approx(np.degrees(0.05), abs=1e-4)
    assert by_name["eth/0"]["rotation_error_deg"] < 1e-3 and by_name["eth/0"]["translation_error"] < 1e-3
    # the report rereads out/config.toml and finds the files its relative paths name (runs.jsonl's config_folder),
    # so every problem has its aligned clouds, also when the report is rebuilt alone
    runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert runs[-1]["config_folder"] == ".."
    for png in out.glob("aligned_*.png"):
        png.unlink()
    from regpipe.bench.report import build_report

    from regpipe.bench.plots import slug

    build_report(out)
    names = ("3dm/0-1", "3dm/1-2", "eth/0", "eth/1", "kitti/0-2", "pair")  # "/" flattened: a hash keeps them apart
    assert sorted(p.name for p in out.glob("aligned_*.png")) == sorted(f"aligned_{slug(n)}.png" for n in names)
    assert slug("3dm/0-1").startswith("3dm_0-1-") and slug("pair") == "pair"
