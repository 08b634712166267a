"""Issue 12, files: nothing a user had is lost on a full disk, and hostile files are refused quickly.

A full disk is provoked for real where it can be: the temporary file of an atomic
write is pointed at /dev/full, whose every write the kernel refuses with ENOSPC;
``fsync`` reporting ENOSPC (as filesystems with delayed allocation do) is
monkeypatched; and where this process may mount one, a 64 KiB tmpfs really fills up.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import regpipe
from regpipe import InputError, PointCloud
from regpipe import files as files_module
from regpipe.bench import plots, results
from regpipe.bench.report import build_report
from regpipe.bench.summary import summarise, write_csv
from regpipe.kit.validators import MAX_SAMPLE_POINTS
from regpipe.cli import main
from regpipe.io import MAX_LINE, read_cloud, write_cloud, write_ply
from regpipe.io.common import CHUNK

CLOUD_SUFFIXES = [".ply", ".pcd", ".las", ".laz", ".npy", ".xyz", ".txt", ".csv", ".pts"]
TEXT_SUFFIXES = [".xyz", ".txt", ".csv", ".pts"]
FULL = os.strerror(errno.ENOSPC)  # "No space left on device"


@pytest.fixture
def cloud() -> PointCloud:
    return PointCloud(np.random.default_rng(0).normal(size=(300, 3)))


@pytest.fixture
def other() -> PointCloud:
    return PointCloud(np.random.default_rng(1).normal(size=(500, 3)))


def fill_the_disk(monkeypatch, how: str, only: str | None = None) -> None:
    """From now on, atomic writes (of the file named ``only``, or all) fail as on a full disk."""
    if how == "write":
        if not os.path.exists("/dev/full"):
            pytest.skip("no /dev/full here")
        real = tempfile.mkstemp

        def mkstemp(*args, **kwargs):
            fd, name = real(*args, **kwargs)  # the temporary file is made, as it would be ...
            if only is None or Path(name).name.startswith(f".{only}."):
                full = os.open("/dev/full", os.O_WRONLY)  # ... but every byte written to it is refused
                os.dup2(full, fd)
                os.close(full)
            return fd, name

        monkeypatch.setattr(files_module.tempfile, "mkstemp", mkstemp)
    else:
        def fsync(fd):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(files_module.os, "fsync", fsync)


def folder_state(folder: Path) -> dict[str, bytes]:
    """Every file in ``folder`` (temporary ones included: they start with a dot) and its bytes."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "internal error" not in err, err
    return err.rstrip("\n")


# --------------------------------------------------------------------------- A: clouds


@pytest.mark.parametrize("suffix", CLOUD_SUFFIXES)
def test_cloud_writes_read_back_and_leave_no_temporary_file(tmp_path, cloud, suffix):
    path = tmp_path / f"cloud{suffix}"
    write_cloud(path, cloud)
    # LAS stores integers times a scale: these random coordinates come back quantised to it (1e-6 here)
    tolerance = 5e-7 if suffix in (".las", ".laz") else 0.0
    np.testing.assert_allclose(read_cloud(path).points, cloud.points, rtol=0, atol=tolerance)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    assert path.stat().st_mode & 0o777 == 0o644


def test_npy_is_what_np_save_writes(tmp_path, cloud):
    write_cloud(tmp_path / "ours.npy", cloud)
    np.save(tmp_path / "numpy.npy", cloud.points, allow_pickle=False)
    assert (tmp_path / "ours.npy").read_bytes() == (tmp_path / "numpy.npy").read_bytes()


@pytest.mark.parametrize("how", ["write", "fsync"])
@pytest.mark.parametrize("suffix", CLOUD_SUFFIXES)
def test_a_failed_cloud_write_leaves_the_old_file(tmp_path, monkeypatch, cloud, other, suffix, how):
    path = tmp_path / f"cloud{suffix}"
    write_cloud(path, cloud)
    before = folder_state(tmp_path)
    fill_the_disk(monkeypatch, how)
    with pytest.raises(InputError) as info:
        write_cloud(path, other)
    assert str(info.value) == f"{path}: cannot write ({FULL})"
    assert folder_state(tmp_path) == before  # the old bytes, and no temporary file


def test_a_failed_write_of_a_new_file_leaves_nothing(tmp_path, monkeypatch, cloud):
    fill_the_disk(monkeypatch, "write")
    with pytest.raises(InputError, match="cannot write"):
        write_ply(tmp_path / "new.ply", cloud)
    assert list(tmp_path.iterdir()) == []


def test_a_link_is_written_through_not_replaced(tmp_path, cloud):
    target = tmp_path / "real.ply"
    write_ply(target, cloud)
    (tmp_path / "link.ply").symlink_to(target)
    write_cloud(tmp_path / "link.ply", PointCloud(cloud.points[:10]))
    assert (tmp_path / "link.ply").is_symlink() and len(read_cloud(target)) == 10


@pytest.mark.parametrize("how", ["write", "fsync"])
def test_sample_onto_its_own_input_on_a_full_disk_keeps_the_input(tmp_path, monkeypatch, capsys, cloud, how):
    path = tmp_path / "only-copy.ply"
    write_ply(path, cloud)
    before = folder_state(tmp_path)
    fill_the_disk(monkeypatch, how)
    assert main(["sample", str(path), "--sampler", "identity", "--output", str(path)]) == 2
    assert one_line(capsys) == f"regpipe: error: {path}: cannot write ({FULL})"
    assert folder_state(tmp_path) == before


@pytest.mark.parametrize("suffix", [".xyz", ".npy"])
def test_run_output_onto_its_source_on_a_full_disk_keeps_the_source(tmp_path, monkeypatch, capsys, cloud, suffix):
    source = tmp_path / f"source{suffix}"
    write_cloud(source, cloud)
    write_cloud(tmp_path / "target.ply", cloud.transformed(regpipe.RigidTransform.from_rotvec([0, 0, 0.01], [0, 0, 0])))
    before = folder_state(tmp_path)
    fill_the_disk(monkeypatch, "write")
    argv = ["run", str(source), str(tmp_path / "target.ply"), "--index", "kdtree", "--registrar",
            "icp(max_iterations=2)", "--output", str(source)]
    assert main(argv) == 2
    assert one_line(capsys) == f"regpipe: error: {source}: cannot write ({FULL})"
    assert folder_state(tmp_path) == before


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 64 KiB tmpfs, if this process may mount one (root with the capability); else the test is skipped."""
    folder = tmp_path / "tiny"
    folder.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], capture_output=True)


def test_sample_onto_its_own_input_on_a_really_full_tmpfs(small_tmpfs, capsys):
    path = small_tmpfs / "only-copy.ply"
    write_ply(path, PointCloud(np.random.default_rng(2).normal(size=(1600, 3))))  # 38 KB of 64: no room for two
    before = folder_state(small_tmpfs)
    assert main(["sample", str(path), "--sampler", "identity", "--output", str(path)]) == 2
    assert one_line(capsys) == f"regpipe: error: {path}: cannot write ({FULL})"
    assert folder_state(small_tmpfs) == before


# --------------------------------------------------------------------------- A: bench outputs


def record(pipeline: str = "a", trial: int = 0) -> dict:
    """A finished task's record, as small as the summary, plots and report accept."""
    history = [{"elapsed_s": 0.0, "rotation_error_deg": 10.0, "translation_error_rel": 0.1},
               {"elapsed_s": 0.01, "rotation_error_deg": 0.1, "translation_error_rel": 0.001}]
    return {"problem": "p", "pipeline": pipeline, "trial": trial, "status": "ok", "success": True,
            "initial_rotation_deg": 10.0 + trial, "rotation_error_deg": 0.1, "translation_error_rel": 0.001,
            "iterations": 1, "time_to_accuracy_s": 0.01, "history": history,
            "timings": {"sample_s": 0.001, "index_build_s": 0.002, "register_s": 0.01, "total_s": 0.013,
                        "warmup_s": 0.0}}


@pytest.fixture(scope="module")
def reported_once(tmp_path_factory) -> Path:
    lines = [record(p, t) for p in ("a", "b") for t in range(2)]
    folder = tmp_path_factory.mktemp("reported")
    (folder / results.RESULTS).write_text("".join(json.dumps(r) + "\n" for r in lines))
    build_report(folder)
    return folder


@pytest.fixture
def reported(reported_once, tmp_path) -> Path:
    """A results folder whose report was built once: the files a failed rebuild must not cost (a copy of one
    built for the module: each test changes its own)."""
    folder = tmp_path / "reported"
    shutil.copytree(reported_once, folder)
    return folder


OUTPUTS = ["summary.csv", "convergence_p.png", "success_by_angle.png", "stage_times.png", "report.html"]


def test_the_report_writes_every_output(reported):
    assert set(OUTPUTS) <= set(folder_state(reported))


@pytest.mark.parametrize("name", OUTPUTS)
def test_a_failed_report_output_leaves_the_old_one_whole(reported, monkeypatch, capsys, name):
    before = folder_state(reported)
    fill_the_disk(monkeypatch, "write", only=name)
    assert main(["report", str(reported)]) == 2
    assert one_line(capsys) == f"regpipe: error: {reported / name}: {FULL}"
    after = folder_state(reported)
    assert after[name] == before[name] and set(after) == set(before)  # and no temporary file left


@pytest.mark.parametrize("write", [
    lambda folder: write_csv(summarise([record()]), folder / "summary.csv"),
    lambda folder: plots.stage_times(summarise([record()]), folder),
    lambda folder: plots.success_by_angle([record()], folder),
    lambda folder: plots.convergence([record()], "p", folder, (1.0, 0.01)),
], ids=["summary.csv", "stage_times", "success_by_angle", "convergence"])
def test_bench_writers_fail_with_the_path_when_fsync_does(reported, monkeypatch, write):
    before = folder_state(reported)
    fill_the_disk(monkeypatch, "fsync")
    with pytest.raises(OSError) as info:
        write(reported)
    assert info.value.errno == errno.ENOSPC and Path(info.value.filename).parent == reported
    assert folder_state(reported) == before


# --------------------------------------------------------------------------- B: bounded reading


GARBAGE = {"zeros": (b"\0", 50_000_000), "no-end_header-line": (b"comment end_header is not the last line\n", 200_000)}


@pytest.mark.parametrize("garbage", GARBAGE)
def test_a_ply_header_without_end_header_is_refused_without_parsing_it(tmp_path, garbage):
    # plyfile reads a header byte by byte: 50 MB of it would take it minutes
    path = tmp_path / "garbage.ply"
    piece, times = GARBAGE[garbage]
    path.write_bytes(b"ply\nformat binary_little_endian 1.0\n" + piece * times)
    with pytest.raises(InputError, match=r"garbage\.ply: PLY header has no end_header line in its first 65,536 bytes"):
        read_cloud(path)


def test_a_long_but_bounded_ply_header_is_read(tmp_path, cloud):
    path = tmp_path / "comments.ply"
    write_ply(path, cloud)
    data = path.read_bytes()
    comments = b"".join(b"comment %05d padding to make a long header\n" % i for i in range(1400))  # ~60 KB
    path.write_bytes(data.replace(b"comment written by regpipe\n", comments, 1))
    assert len(comments) > 60_000
    np.testing.assert_array_equal(read_cloud(path).points, cloud.points)


@pytest.mark.parametrize("suffix", TEXT_SUFFIXES)
def test_a_10_mb_one_line_text_file_is_refused(tmp_path, suffix):
    path = tmp_path / f"one-line{suffix}"
    path.write_bytes(b"1 " * 5_000_000)
    with pytest.raises(InputError, match=rf"one-line\{suffix}:1: line longer than 65,536 bytes"):
        read_cloud(path)


def test_a_long_line_further_down_is_named(tmp_path):
    path = tmp_path / "later.xyz"
    path.write_text("1 2 3\n" * 10 + "4" * 100_000 + "\n" + "1 2 3\n")
    with pytest.raises(InputError, match=r"later\.xyz:11: line longer than"):
        read_cloud(path)


def test_a_line_at_the_limit_is_read(tmp_path):
    path = tmp_path / "wide.xyz"
    path.write_text("1 2 3\r\n" + "1 2 3".rjust(MAX_LINE) + "\r\n4 5 6\r\n")
    np.testing.assert_array_equal(read_cloud(path).points, [[1, 2, 3], [1, 2, 3], [4, 5, 6]])


def test_line_numbers_hold_across_a_crlf_cut_between_chunks(tmp_path):
    rows = b"1 2 3\r\n" * 149_795
    data = b"1 2 3".ljust(CHUNK + 1 - len(rows) - 2) + b"\r\n" + rows
    assert data[CHUNK - 1:CHUNK + 1] == b"\r\n"  # the first chunk read ends between CR and LF
    path = tmp_path / "crlf.xyz"
    path.write_bytes(data)
    assert len(read_cloud(path)) == 149_796
    path.write_bytes(data + b"7" * (MAX_LINE + 1) + b"\r\n")
    with pytest.raises(InputError, match=r"crlf\.xyz:149797: line longer than"):
        read_cloud(path)


def test_a_too_long_line_is_a_one_line_cli_error(tmp_path, capsys):
    path = tmp_path / "one-line.xyz"
    path.write_bytes(b"0" * 10_000_000)
    assert main(["sample", str(path), "--sampler", "identity", "--output", str(tmp_path / "out.ply")]) == 2
    assert one_line(capsys).startswith(f"regpipe: error: {path}:1: line longer than 65,536 bytes")
    assert not (tmp_path / "out.ply").exists()


def report_in_a_subprocess(folder: Path) -> subprocess.CompletedProcess:
    """`regpipe report`, killed after a minute: a hang fails the test instead of stalling the suite."""
    return subprocess.run([sys.executable, "-m", "regpipe", "report", str(folder)], capture_output=True, text=True,
                          timeout=60)


def failed_record() -> str:
    return '{"problem": "p", "pipeline": "a", "trial": 0, "status": "error", "success": false}\n'


@pytest.mark.parametrize("name", [results.RESULTS, results.RUNS, "config.toml"])
@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
@pytest.mark.slow  # regpipe in a process a hang cannot stall
def test_report_refuses_a_results_file_that_is_not_a_regular_file(tmp_path, name, kind):
    if name != results.RESULTS:
        (tmp_path / results.RESULTS).write_text(failed_record())
    path = tmp_path / name
    if kind == "fifo":
        os.mkfifo(path)
        expected = f"regpipe: error: {path}: not a regular file but a FIFO"
    else:
        path.symlink_to("/dev/zero")
        expected = f"regpipe: error: {path}: not a regular file but a link to a character device (/dev/zero)"
    done = report_in_a_subprocess(tmp_path)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith(expected), done.stderr
    assert not (tmp_path / "report.html").exists()


def test_resuming_refuses_a_fifo_too(tmp_path):
    # bench's Appender repairs results.jsonl first: rb+ on a FIFO would block on the read
    os.mkfifo(tmp_path / results.RESULTS)
    with pytest.raises(InputError, match="not a regular file but a FIFO"):
        results.repair(tmp_path / results.RESULTS)


def test_missing_results_files_are_still_fine(tmp_path):
    assert results.read(tmp_path / results.RESULTS) == []
    assert results.read_runs(tmp_path / results.RUNS) == results.Runs((), ())
    results.repair(tmp_path / results.RESULTS)


@pytest.fixture(scope="module")
def many_points() -> PointCloud:
    return PointCloud(np.random.default_rng(3).normal(size=(40_000, 3)))


@pytest.mark.parametrize("ratio, asked", [(3000.0, "120,000,000"), (1e300, "4e+304")])
def test_lloyd_ratio_cannot_get_around_the_point_cap(many_points, ratio, asked):
    sampler = regpipe.create("sampler", f"lloyd(ratio={ratio!r})")
    message = (rf"lloyd sampling: parameter 'ratio' = {ratio!r} asks for {asked} points from 40,000; "
               rf"at most {MAX_SAMPLE_POINTS:,} may be asked for")
    with pytest.raises(InputError, match=message.replace("+", r"\+")):
        sampler.sample(many_points, np.random.default_rng(0))


def test_lloyd_ratio_at_the_cap_is_allowed():
    sampler = regpipe.create("sampler", "lloyd(ratio=2500.0)")
    assert sampler._count_of_ratio(40_000) == MAX_SAMPLE_POINTS


@pytest.mark.parametrize("kind", ["fifo", "device link", "folder"])
def test_writers_refuse_what_is_not_a_regular_file_and_leave_it(tmp_path, kind, capsys):
    """--output onto a named pipe, a link to a device, or a folder: one line, exit 2, the node as it was (the
    rename of a temporary file would have replaced it with a file)."""
    target = tmp_path / "out.ply"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "device link":
        target.symlink_to("/dev/null")
    else:
        target.mkdir()
    code = main(["sample", "dataset:stanford-bunny", "--sampler", "random(n=100)", "--output", str(target)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert ("directory" if kind == "folder" else "not a regular file") in err and str(target) in err
    if kind == "fifo":
        assert target.is_fifo()
    elif kind == "device link":
        assert target.is_symlink() and Path("/dev/null").is_char_device()
    else:
        assert target.is_dir() and not list(target.iterdir())
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # no temporary file left behind
