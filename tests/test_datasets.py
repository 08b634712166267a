"""The dataset registry, Bunny scan poses, local lookup, and downloads (from a local HTTP server only)."""

from __future__ import annotations

import gzip
import hashlib
import http.server
import io
import socket
import tarfile
import threading
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from regpipe import DatasetError, PointCloud, RigidTransform, read_cloud, write_ply
from regpipe import datasets
from regpipe.datasets import Dataset, bunny_scans
from regpipe.datasets.download import Download, fetch

BUNDLED = [name for name, dataset in datasets.DATASETS.items() if dataset.bundled]


@pytest.fixture(autouse=True)
def isolated(tmp_path, monkeypatch):
    """No test sees the user's cache or data folder, and no request goes through a proxy."""
    monkeypatch.setenv("REGPIPE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("REGPIPE_DATA_DIR", raising=False)
    for name in ("no_proxy", "NO_PROXY"):
        monkeypatch.setenv(name, "*")


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def files_under(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if not p.is_dir()) if folder.exists() else []


def assert_same_cloud(a: PointCloud, b: PointCloud) -> None:
    np.testing.assert_array_equal(a.points, b.points)
    for x, y in ((a.normals, b.normals), (a.faces, b.faces)):
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)


# --------------------------------------------------------------------------- (a) bundled datasets


def test_bundled_datasets_are_the_mesh_and_ten_scans():
    assert set(BUNDLED) == {"stanford-bunny", *(f"stanford-bunny-scans/{s}" for s in bunny_scans.SCANS)}
    assert len(BUNDLED) == 11


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_dataset_loads_with_stated_point_count(name):
    dataset = datasets.get(name)
    found = datasets.path(name)
    assert found.is_file()
    assert found.is_relative_to(datasets.BUNDLED)
    cloud = datasets.load(name)
    assert dataset.points is not None
    assert len(cloud) == dataset.points
    assert np.isfinite(cloud.points).all()


def test_bunny_mesh_registry_entry():
    assert datasets.get("stanford-bunny").points == 35947
    assert datasets.load("stanford-bunny").faces.shape == (69451, 3)


def test_every_scan_has_a_pose_in_bun_conf():
    assert set(bunny_scans.poses()) == set(bunny_scans.SCANS)
    assert np.array_equal(datasets.scan_pose("bun000").matrix, np.eye(4))


# --------------------------------------------------------------------------- (b) bun.conf poses


@pytest.fixture(scope="module")
def bun000_tree():
    return cKDTree(datasets.load("stanford-bunny-scans/bun000").points)


@pytest.fixture(scope="module")
def bun045_points():
    return datasets.load("stanford-bunny-scans/bun045").points


def fraction_within(tree: cKDTree, points: np.ndarray, radius: float = 0.001) -> float:
    distances, _ = tree.query(points, distance_upper_bound=radius)
    return float(np.mean(distances <= radius))


def bun_conf_entry(scan: str) -> tuple[list[float], list[float]]:
    """(translation, quaternion xyzw) of one scan, read from bun.conf independently of regpipe."""
    for line in (bunny_scans.scans_folder() / "bun.conf").read_text().splitlines():
        fields = line.split()
        if fields[:2] == ["bmesh", f"{scan}.ply"]:
            return [float(v) for v in fields[2:5]], [float(v) for v in fields[5:9]]
    raise AssertionError(f"{scan} not in bun.conf")


def test_relative_pose_aligns_bun045_onto_bun000(bun000_tree, bun045_points):
    moved = datasets.relative_pose("bun045", "bun000").apply(bun045_points)
    assert fraction_within(bun000_tree, moved) >= 0.90


def test_unmoved_bun045_does_not_align(bun000_tree, bun045_points):
    assert fraction_within(bun000_tree, bun045_points) < 0.50


def test_wrong_quaternion_convention_does_not_align(bun000_tree, bun045_points):
    # reading bun.conf's quaternion as the scan-to-world rotation (no inverse) is the classic mistake
    translation, quaternion = bun_conf_entry("bun045")
    wrong = RigidTransform.from_rotation_translation(Rotation.from_quat(quaternion).as_matrix(), translation)
    assert fraction_within(bun000_tree, wrong.apply(bun045_points)) < 0.50
    # and the right reading of the same line is what regpipe uses
    right = RigidTransform.from_rotation_translation(Rotation.from_quat(quaternion).inv().as_matrix(), translation)
    np.testing.assert_allclose(datasets.scan_pose("bun045").matrix, right.matrix, rtol=0, atol=1e-12)


@pytest.mark.parametrize("scan", ["bun000", "bun045", "chin", "top3"])
def test_relative_pose_to_itself_is_identity(scan):
    np.testing.assert_allclose(datasets.relative_pose(scan, scan).matrix, np.eye(4), rtol=0, atol=1e-12)


def test_relative_pose_reversed_is_the_inverse():
    forward = datasets.relative_pose("bun045", "chin")
    backward = datasets.relative_pose("chin", "bun045")
    np.testing.assert_allclose((backward @ forward).matrix, np.eye(4), rtol=0, atol=1e-12)


def test_ground_truth_scan_to_mesh_is_the_scan_pose():
    truth = datasets.ground_truth("stanford-bunny-scans/bun045", "stanford-bunny")
    np.testing.assert_allclose(truth.matrix, datasets.scan_pose("bun045").matrix, rtol=0, atol=1e-15)


def test_ground_truth_between_scans_is_the_relative_pose():
    truth = datasets.ground_truth("stanford-bunny-scans/bun045", "stanford-bunny-scans/bun090")
    np.testing.assert_allclose(truth.matrix, datasets.relative_pose("bun045", "bun090").matrix, rtol=0, atol=1e-12)


def test_ground_truth_unknown_for_other_datasets():
    assert datasets.ground_truth("stanford-dragon", "stanford-bunny") is None
    assert datasets.ground_truth("stanford-bunny", "stanford-armadillo") is None


def test_unknown_scan_pose():
    with pytest.raises(DatasetError, match="bun999"):
        datasets.scan_pose("bun999")


# --------------------------------------------------------------------------- (c) lookup


def test_data_dir_file_is_found_and_loaded(tmp_path, monkeypatch):
    cloud = PointCloud(np.arange(12.0).reshape(4, 3))
    data = tmp_path / "data"
    target = data / datasets.get("stanford-armadillo").path
    target.parent.mkdir(parents=True)
    write_ply(target, cloud)
    monkeypatch.setenv("REGPIPE_DATA_DIR", str(data))
    assert datasets.path("stanford-armadillo") == target
    assert_same_cloud(datasets.load("stanford-armadillo"), cloud)


def test_data_dir_file_with_wrong_sha256_is_refused(tmp_path, monkeypatch):
    dataset = datasets.get("stanford-armadillo-remesh")
    assert dataset.sha256  # pinned
    data = tmp_path / "data"
    target = data / dataset.path
    target.parent.mkdir(parents=True)
    write_ply(target, PointCloud(np.zeros((3, 3))))
    monkeypatch.setenv("REGPIPE_DATA_DIR", str(data))
    with pytest.raises(DatasetError) as info:
        datasets.path("stanford-armadillo-remesh")
    assert str(target) in str(info.value)
    assert "sha256 does not match" in str(info.value)
    with pytest.raises(DatasetError):
        datasets.load("stanford-armadillo-remesh")


def test_data_dir_file_with_a_pinned_sha256_is_accepted(tmp_path, monkeypatch):
    content = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n"
    data = tmp_path / "data"
    (data / "local").mkdir(parents=True)
    (data / "local" / "one.ply").write_bytes(content)
    monkeypatch.setenv("REGPIPE_DATA_DIR", str(data))
    monkeypatch.setitem(
        datasets.DATASETS, "local-one",
        Dataset("local-one", "one point", "local/one.ply", 1, sha256=("0" * 64, sha256(content))),
    )
    assert datasets.path("local-one") == data / "local" / "one.ply"
    np.testing.assert_array_equal(datasets.load("local-one").points, [[1, 2, 3]])


def test_cache_file_with_wrong_sha256_is_refused(tmp_path):
    dataset = datasets.get("stanford-armadillo-remesh")
    target = tmp_path / "cache" / dataset.path
    target.parent.mkdir(parents=True)
    target.write_bytes(b"not the armadillo")
    with pytest.raises(DatasetError, match="sha256 does not match"):
        datasets.path("stanford-armadillo-remesh")


def test_data_dir_is_preferred_to_cache(tmp_path, monkeypatch):
    relative = datasets.get("stanford-armadillo").path
    for folder in ("data", "cache"):
        (tmp_path / folder / relative).parent.mkdir(parents=True)
        (tmp_path / folder / relative).write_bytes(folder.encode())
    monkeypatch.setenv("REGPIPE_DATA_DIR", str(tmp_path / "data"))
    assert datasets.path("stanford-armadillo") == tmp_path / "data" / relative
    monkeypatch.delenv("REGPIPE_DATA_DIR")
    assert datasets.path("stanford-armadillo") == tmp_path / "cache" / relative


def test_bundled_file_wins_over_data_dir(tmp_path, monkeypatch):
    relative = datasets.get("stanford-bunny").path
    (tmp_path / "data" / relative).parent.mkdir(parents=True)
    (tmp_path / "data" / relative).write_bytes(b"decoy")
    monkeypatch.setenv("REGPIPE_DATA_DIR", str(tmp_path / "data"))
    assert datasets.path("stanford-bunny") == datasets.BUNDLED / relative


def test_unknown_dataset_lists_known_names():
    with pytest.raises(DatasetError) as info:
        datasets.get("stanford-teapot")
    message = str(info.value)
    assert "stanford-teapot" in message
    for name in ("stanford-bunny", "stanford-dragon", "stanford-armadillo", "stanford-bunny-scans/bun045"):
        assert name in message
    with pytest.raises(DatasetError, match="stanford-teapot"):
        datasets.path("stanford-teapot")


@pytest.mark.parametrize("data_dir_set", [False, True], ids=["no-data-dir", "empty-data-dir"])
def test_missing_dataset_mentions_data_dir(tmp_path, monkeypatch, data_dir_set):
    if data_dir_set:
        (tmp_path / "data").mkdir()
        monkeypatch.setenv("REGPIPE_DATA_DIR", str(tmp_path / "data"))
    with pytest.raises(DatasetError) as info:
        datasets.path("stanford-armadillo-remesh", download=True)  # nothing to download from, either
    message = str(info.value)
    assert "REGPIPE_DATA_DIR" in message
    assert "armadillo/armadillo_remesh.ply" in message


def test_missing_downloadable_dataset_says_how_to_fetch():
    with pytest.raises(DatasetError) as info:
        datasets.path("stanford-dragon")  # download=False: no network
    assert "REGPIPE_DATA_DIR" in str(info.value)
    assert "regpipe datasets fetch stanford-dragon" in str(info.value)


# --------------------------------------------------------------------------- (d) downloads


class LocalServer:
    """A ThreadingHTTPServer on 127.0.0.1 serving the files in ``root``.

    ``/truncated/NAME`` sends NAME with a Content-Length twice its size;
    ``/chunked-truncated/NAME`` starts a chunked body and hangs up mid-chunk.
    """

    def __init__(self, root: Path):
        self.root = root
        self.requests: list[str] = []
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                server.requests.append(self.path)
                kind, _, rest = self.path.lstrip("/").partition("/")
                if kind in ("truncated", "chunked-truncated"):
                    name = rest
                else:
                    kind, name = "plain", self.path.lstrip("/")
                file = server.root / name
                if not name or not file.is_file():
                    self.send_error(404)
                    return
                body = file.read_bytes()
                if kind == "chunked-truncated":
                    self.protocol_version = "HTTP/1.1"
                    self.close_connection = True
                    self.send_response(200)
                    self.send_header("Transfer-Encoding", "chunked")
                    self.end_headers()
                    self.wfile.write(b"%x\r\n" % (2 * len(body)) + body)
                    return
                self.send_response(200)
                self.send_header("Content-Length", str(2 * len(body) if kind == "truncated" else len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.05,), daemon=True)
        self.thread.start()

    def url(self, name: str) -> str:
        return f"http://127.0.0.1:{self.httpd.server_port}/{name}"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join()


@pytest.fixture
def server(tmp_path):
    root = tmp_path / "www"
    root.mkdir()
    local = LocalServer(root)
    yield local
    local.close()


@pytest.fixture
def cloud():
    rng = np.random.default_rng(7)
    return PointCloud(rng.normal(size=(30, 3)), normals=rng.normal(size=(30, 3)), faces=rng.integers(0, 30, (10, 3)))


@pytest.fixture
def ply_bytes(tmp_path, cloud):
    path = tmp_path / "source.ply"
    write_ply(path, cloud)
    return path.read_bytes()


def make_tar_gz(members: dict[str, bytes]) -> bytes:
    """A tar.gz holding regular files with exactly these names (no normalisation by tarfile)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buffer.getvalue()


def publish(server: LocalServer, name: str, data: bytes) -> str:
    (server.root / name).write_bytes(data)
    return server.url(name)


def test_fetch_plain_file(tmp_path, server, cloud, ply_bytes):
    url = publish(server, "cloud.ply", ply_bytes)
    destination = tmp_path / "cache" / "plain" / "cloud.ply"
    assert fetch(Download(url, sha256=sha256(ply_bytes)), destination) == destination
    assert destination.read_bytes() == ply_bytes
    assert_same_cloud(read_cloud(destination), cloud)
    assert files_under(destination.parent) == [destination]  # no leftover temporary files
    assert server.requests == ["/cloud.ply"]


def test_fetch_tar_gz_member(tmp_path, server, cloud, ply_bytes):
    archive = make_tar_gz({"model/README": b"hello\n", "model/cloud.ply": ply_bytes})
    url = publish(server, "model.tar.gz", archive)
    destination = tmp_path / "cache" / "model" / "cloud.ply"
    download = Download(url, archive="tar.gz", member="model/cloud.ply", sha256=sha256(ply_bytes))
    fetch(download, destination)
    assert_same_cloud(read_cloud(destination), cloud)
    assert files_under(destination.parent) == [destination]


def test_fetch_tar_gz_member_pinned_by_archive_hash_only(tmp_path, server, cloud, ply_bytes):
    archive = make_tar_gz({"model/cloud.ply": ply_bytes})
    url = publish(server, "model.tar.gz", archive)
    destination = tmp_path / "cache" / "cloud.ply"
    fetch(Download(url, archive="tar.gz", member="model/cloud.ply", archive_sha256=sha256(archive)), destination)
    assert_same_cloud(read_cloud(destination), cloud)


@pytest.mark.parametrize("pin", ["sha256", "archive_sha256"])
def test_fetch_gz(tmp_path, server, cloud, ply_bytes, pin):
    compressed = gzip.compress(ply_bytes)
    url = publish(server, "cloud.ply.gz", compressed)
    destination = tmp_path / "cache" / "cloud.ply"
    hashes = {"sha256": sha256(ply_bytes), "archive_sha256": sha256(compressed)}
    fetch(Download(url, archive="gz", **{pin: hashes[pin]}), destination)
    assert destination.read_bytes() == ply_bytes
    assert_same_cloud(read_cloud(destination), cloud)
    assert files_under(destination.parent) == [destination]


@pytest.mark.parametrize("pin", ["sha256", "archive_sha256"])
def test_fetch_wrong_sha256_caches_nothing(tmp_path, server, ply_bytes, pin):
    archive = make_tar_gz({"model/cloud.ply": ply_bytes})
    url = publish(server, "model.tar.gz", archive)
    destination = tmp_path / "cache" / "model" / "cloud.ply"
    download = Download(url, archive="tar.gz", member="model/cloud.ply", **{pin: "0" * 64})
    with pytest.raises(DatasetError) as info:
        fetch(download, destination)
    assert "sha256 mismatch" in str(info.value)
    assert url in str(info.value)
    assert not destination.exists()
    assert files_under(tmp_path / "cache") == []


def test_fetch_existing_destination_is_kept_when_the_new_copy_fails(tmp_path, server, ply_bytes):
    url = publish(server, "cloud.ply", ply_bytes)
    destination = tmp_path / "cache" / "cloud.ply"
    destination.parent.mkdir(parents=True)
    destination.write_bytes(b"old copy")
    with pytest.raises(DatasetError):
        fetch(Download(url, sha256="0" * 64), destination)
    assert destination.read_bytes() == b"old copy"
    assert files_under(destination.parent) == [destination]


def test_fetch_archive_without_the_member(tmp_path, server, ply_bytes):
    url = publish(server, "model.tar.gz", make_tar_gz({"model/other.ply": ply_bytes}))
    destination = tmp_path / "cache" / "cloud.ply"
    with pytest.raises(DatasetError) as info:
        fetch(Download(url, archive="tar.gz", member="model/cloud.ply", sha256=sha256(ply_bytes)), destination)
    assert "no member 'model/cloud.ply'" in str(info.value)
    assert files_under(tmp_path / "cache") == []


def test_fetch_member_that_is_a_symlink(tmp_path, server):
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        link = tarfile.TarInfo("model/cloud.ply")
        link.type = tarfile.SYMTYPE
        link.linkname = "../../../../etc/passwd"
        tar.addfile(link)
    url = publish(server, "link.tar.gz", buffer.getvalue())
    destination = tmp_path / "cache" / "cloud.ply"
    with pytest.raises(DatasetError, match="not a regular file"):
        fetch(Download(url, archive="tar.gz", member="model/cloud.ply", sha256="0" * 64), destination)
    assert files_under(tmp_path / "cache") == []


@pytest.mark.parametrize("evil", ["../evil.ply", "/abs.ply", "model/../../evil.ply", "ABSOLUTE"])
def test_fetch_refuses_members_outside_the_archive(tmp_path, server, ply_bytes, monkeypatch, evil):
    if evil == "ABSOLUTE":
        evil = str(tmp_path / "abs-in-tmp.ply")
    workdir = tmp_path / "work" / "dir"
    workdir.mkdir(parents=True)
    monkeypatch.chdir(workdir)  # a relative escape from here would land inside tmp_path
    url = publish(server, "evil.tar.gz", make_tar_gz({evil: ply_bytes}))
    destination = tmp_path / "cache" / "sub" / "cloud.ply"
    before = files_under(tmp_path)
    with pytest.raises(DatasetError) as info:
        fetch(Download(url, archive="tar.gz", member=evil, sha256=sha256(ply_bytes)), destination)
    assert "outside the archive" in str(info.value)
    assert files_under(tmp_path) == before
    assert not Path("/abs.ply").exists()


def test_fetch_refuses_archive_with_an_escaping_member_before_the_wanted_one(tmp_path, server, ply_bytes):
    url = publish(server, "mixed.tar.gz", make_tar_gz({"../evil.ply": b"evil", "model/cloud.ply": ply_bytes}))
    destination = tmp_path / "cache" / "cloud.ply"
    before = files_under(tmp_path)
    with pytest.raises(DatasetError, match="outside the archive"):
        fetch(Download(url, archive="tar.gz", member="model/cloud.ply", sha256=sha256(ply_bytes)), destination)
    assert files_under(tmp_path) == before


def test_fetch_http_404(tmp_path, server):
    url = server.url("no-such-file.ply")
    destination = tmp_path / "cache" / "cloud.ply"
    with pytest.raises(DatasetError) as info:
        fetch(Download(url, sha256="0" * 64), destination)
    assert url in str(info.value)
    assert "Not Found" in str(info.value)
    assert files_under(tmp_path / "cache") == []
    assert server.requests == ["/no-such-file.ply"]


def test_fetch_connection_refused(tmp_path):
    with socket.socket() as probe:  # a port that nothing listens on once closed
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"http://127.0.0.1:{port}/cloud.ply"
    with pytest.raises(DatasetError, match="download failed"):
        fetch(Download(url, sha256="0" * 64), tmp_path / "cache" / "cloud.ply", timeout=5)
    assert files_under(tmp_path / "cache") == []


@pytest.mark.parametrize("route", ["truncated", "chunked-truncated"])
def test_fetch_truncated_download_caches_nothing(tmp_path, server, ply_bytes, route):
    publish(server, "cloud.ply", ply_bytes)
    url = server.url(f"{route}/cloud.ply")
    destination = tmp_path / "cache" / "cloud.ply"
    # the pinned hash is that of the full file, so only the truncation can make this fail
    with pytest.raises(DatasetError) as info:
        fetch(Download(url, sha256=sha256(ply_bytes)), destination, timeout=5)
    assert url in str(info.value)
    assert not destination.exists()
    assert files_under(tmp_path / "cache") == []


def test_fetch_truncated_download_message_gives_sizes(tmp_path, server, ply_bytes):
    publish(server, "cloud.ply", ply_bytes)
    with pytest.raises(DatasetError) as info:
        fetch(Download(server.url("truncated/cloud.ply"), sha256=sha256(ply_bytes)), tmp_path / "c" / "x.ply")
    assert f"after {len(ply_bytes)} of {2 * len(ply_bytes)} bytes" in str(info.value)


@pytest.mark.parametrize("archive", ["gz", "tar.gz"])
def test_fetch_corrupt_archive(tmp_path, server, archive):
    junk = b"this is not compressed at all\n" * 10
    url = publish(server, "junk", junk)
    download = Download(url, archive=archive, member="model/cloud.ply" if archive == "tar.gz" else None,
                        archive_sha256=sha256(junk))
    with pytest.raises(DatasetError, match="not a valid"):
        fetch(download, tmp_path / "cache" / "cloud.ply")
    assert files_under(tmp_path / "cache") == []


def test_download_must_pin_a_hash():
    with pytest.raises(ValueError, match="pin"):
        Download("http://127.0.0.1/x.ply")
    with pytest.raises(ValueError, match="member"):
        Download("http://127.0.0.1/x.tar.gz", archive="tar.gz", sha256="0" * 64)


# --------------------------------------------------------------------------- path(download=True) end to end


@pytest.fixture
def served_dataset(server, cloud, ply_bytes, monkeypatch):
    """A registry entry 'test-cloud' whose file comes from the local server's tar.gz."""
    url = publish(server, "model.tar.gz", make_tar_gz({"model/cloud.ply": ply_bytes}))
    digest = sha256(ply_bytes)
    dataset = Dataset(
        "test-cloud", "a small cloud served locally", "test/model/cloud.ply", len(cloud), sha256=(digest,),
        download=Download(url, archive="tar.gz", member="model/cloud.ply", sha256=digest),
    )
    monkeypatch.setitem(datasets.DATASETS, "test-cloud", dataset)
    return dataset


def test_path_download_fetches_once_then_uses_the_cache(tmp_path, server, cloud, served_dataset):
    with pytest.raises(DatasetError, match="regpipe datasets fetch test-cloud"):
        datasets.path("test-cloud")  # not asked to download
    assert server.requests == []

    expected = tmp_path / "cache" / served_dataset.path
    first = datasets.path("test-cloud", download=True)
    assert first == expected
    assert len(server.requests) == 1
    assert_same_cloud(read_cloud(first), cloud)

    second = datasets.path("test-cloud", download=True)
    assert second == expected
    assert len(server.requests) == 1  # served from the cache
    loaded = datasets.load("test-cloud")
    assert len(loaded) == served_dataset.points
    assert_same_cloud(loaded, cloud)
    assert len(server.requests) == 1
    assert files_under(tmp_path / "cache") == [expected]


def test_path_download_bad_hash_caches_nothing(tmp_path, server, served_dataset, monkeypatch):
    broken = Dataset(
        "test-cloud", "wrong hash", served_dataset.path,
        download=Download(served_dataset.download.url, archive="tar.gz", member="model/cloud.ply", sha256="0" * 64),
    )
    monkeypatch.setitem(datasets.DATASETS, "test-cloud", broken)
    with pytest.raises(DatasetError, match="sha256 mismatch"):
        datasets.path("test-cloud", download=True)
    assert files_under(tmp_path / "cache") == []
    with pytest.raises(DatasetError):
        datasets.path("test-cloud")
    assert len(server.requests) == 1


def test_path_download_truncated_caches_nothing(tmp_path, server, served_dataset, monkeypatch):
    truncated = Dataset(
        "test-cloud", "truncated", served_dataset.path,
        download=Download(server.url("truncated/model.tar.gz"), archive="tar.gz", member="model/cloud.ply",
                          sha256=served_dataset.download.sha256),
    )
    monkeypatch.setitem(datasets.DATASETS, "test-cloud", truncated)
    with pytest.raises(DatasetError, match="download ended"):
        datasets.path("test-cloud", download=True)
    assert files_under(tmp_path / "cache") == []


def test_corrupted_cached_copy_is_refused(tmp_path, served_dataset):
    cached = datasets.path("test-cloud", download=True)
    cached.write_bytes(cached.read_bytes()[:-1])
    with pytest.raises(DatasetError, match="sha256 does not match"):
        datasets.path("test-cloud", download=True)
