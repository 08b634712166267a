"""PCD and LAS/LAZ clouds: exact round trips, files written by hand in PCL's layout and by Open3D, hostile files."""

from __future__ import annotations

import errno
import importlib.util
import os
import struct
from pathlib import Path

import laspy
import lzf
import numpy as np
import pytest

from regpipe import InputError, PointCloud, read_cloud, write_cloud
from regpipe.cli import main
from regpipe.io import SUFFIXES, write_las, write_pcd

DATA = ["ascii", "binary", "binary_compressed"]


@pytest.fixture
def rng():
    return np.random.default_rng(2024)


@pytest.fixture
def cloud(rng):
    normals = rng.normal(size=(60, 3))
    return PointCloud(rng.normal(size=(60, 3)) * 100, normals=normals / np.linalg.norm(normals, axis=1, keepdims=True))


@pytest.fixture
def grid(rng):
    """Coordinates k * 0.001 (millimetres, in metres), which LAS can hold exactly."""
    return PointCloud(rng.integers(-2_000_000, 2_000_000, size=(80, 3)) * 0.001)


def assert_error(path, *fragments):
    """read_cloud(path) raises a one-line InputError naming the path and containing each fragment."""
    with pytest.raises(InputError) as info:
        read_cloud(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message, message
    rest = message.replace(str(path), "")
    for fragment in fragments:
        assert fragment in rest, f"{fragment!r} not in {message!r}"
    return message


def pcd_header(fields, sizes, types, counts, width, height=1, data="binary", points=None):
    """A PCD header as PCL writes it."""
    points = width * height if points is None else points
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {' '.join(fields)}\n"
            f"SIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\nCOUNT {' '.join(map(str, counts))}\n"
            f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n").encode()


XYZ = dict(fields=["x", "y", "z"], sizes=[4, 4, 4], types=["F", "F", "F"], counts=[1, 1, 1])


def test_both_formats_are_known_suffixes():
    assert {".pcd", ".las", ".laz"} <= SUFFIXES


# --------------------------------------------------------------------------- PCD round trips


@pytest.mark.parametrize("data", DATA)
@pytest.mark.parametrize("with_normals", [True, False], ids=["normals", "points"])
def test_pcd_round_trip_is_bit_exact(tmp_path, cloud, data, with_normals):
    original = cloud if with_normals else PointCloud(cloud.points)
    path = tmp_path / "cloud.pcd"
    write_pcd(path, original, data=data)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points, original.points)
    if with_normals:
        np.testing.assert_array_equal(back.normals, original.normals)
    else:
        assert back.normals is None
    header = path.read_bytes().split(b"DATA")[0].decode()
    assert f"SIZE {' '.join(['8'] * (6 if with_normals else 3))}\n" in header  # doubles: nothing rounded
    assert f"DATA {data}\n".encode() in path.read_bytes()


def test_pcd_binary_compressed_of_data_that_shrinks(tmp_path):
    original = PointCloud(np.repeat([[1.0, 2.0, 3.0], [0.5, -0.25, 8.0]], 500, axis=0))
    path = tmp_path / "flat.pcd"
    write_pcd(path, original, data="binary_compressed")
    assert path.stat().st_size < 24 * len(original) // 4
    np.testing.assert_array_equal(read_cloud(path).points, original.points)


def test_write_cloud_writes_binary_pcd(tmp_path, cloud):
    path = tmp_path / "out.pcd"
    write_cloud(path, cloud)
    assert b"\nDATA binary\n" in path.read_bytes()[:400]
    np.testing.assert_array_equal(read_cloud(path).normals, cloud.normals)


def test_write_pcd_refuses_an_unknown_data_kind(tmp_path, cloud):
    with pytest.raises(InputError, match="unknown PCD DATA kind 'zip'"):
        write_pcd(tmp_path / "out.pcd", cloud, data="zip")
    assert not (tmp_path / "out.pcd").exists()


# --------------------------------------------------------------------------- PCD written by hand


FPFH = 33


def organised_fields():
    """x y z, a 33-value FPFH field, normals: what PCL writes for a 4 x 3 organised cloud with 3 holes."""
    rng = np.random.default_rng(7)
    xyz = rng.normal(size=(12, 3)).astype(np.float32)
    fpfh = rng.random(size=(12, FPFH)).astype(np.float32)
    normals = rng.normal(size=(12, 3)).astype(np.float32)
    holes = [1, 6, 11]
    xyz[holes] = np.nan
    normals[holes] = np.nan  # PCL's normal estimation leaves NaN where the point is NaN
    xyz[6, 0] = 0.5  # a hole need not be NaN in every coordinate
    keep = np.setdiff1d(np.arange(12), holes)
    header = dict(fields=["x", "y", "z", "fpfh", "normal_x", "normal_y", "normal_z"], sizes=[4] * 7,
                  types=["F"] * 7, counts=[1, 1, 1, FPFH, 1, 1, 1], width=4, height=3)
    return header, xyz, fpfh, normals, keep


def check_organised(path, xyz, normals, keep):
    back = read_cloud(path)
    assert back.points.dtype == np.float64
    np.testing.assert_array_equal(back.points, xyz[keep].astype(np.float64))  # row after row, holes dropped
    np.testing.assert_array_equal(back.normals, normals[keep].astype(np.float64))


def test_organised_binary_pcd_with_holes_and_a_33_value_field(tmp_path):
    header, xyz, fpfh, normals, keep = organised_fields()
    records = b"".join(struct.pack("<3f", *xyz[i]) + struct.pack(f"<{FPFH}f", *fpfh[i])
                       + struct.pack("<3f", *normals[i]) for i in range(12))
    path = tmp_path / "organised.pcd"
    path.write_bytes(pcd_header(**header) + records)
    check_organised(path, xyz, normals, keep)


def test_nan_normals_at_good_points_leave_the_points_without_normals(tmp_path):
    header, xyz, fpfh, normals, keep = organised_fields()
    normals[keep[0]] = np.nan  # too few neighbours for PCL's normal estimation: the point stays, its normal is NaN
    records = b"".join(struct.pack("<3f", *xyz[i]) + struct.pack(f"<{FPFH}f", *fpfh[i])
                       + struct.pack("<3f", *normals[i]) for i in range(12))
    path = tmp_path / "organised.pcd"
    path.write_bytes(pcd_header(**header) + records)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points, xyz[keep].astype(np.float64))
    assert back.normals is None


def test_organised_binary_compressed_pcd_with_holes_and_a_33_value_field(tmp_path):
    header, xyz, fpfh, normals, keep = organised_fields()
    # PCL's layout: each field for every point in turn (x x x ... y y y ...), a 33-value field 33 values a point
    planes = [xyz[:, 0], xyz[:, 1], xyz[:, 2], fpfh, normals[:, 0], normals[:, 1], normals[:, 2]]
    raw = b"".join(np.ascontiguousarray(p, dtype="<f4").tobytes() for p in planes)
    packed = lzf.compress(raw, len(raw) * 2)
    path = tmp_path / "organised.pcd"
    sizes = struct.pack("<II", len(packed), len(raw))
    path.write_bytes(pcd_header(**header, data="binary_compressed") + sizes + packed)
    check_organised(path, xyz, normals, keep)


def test_organised_ascii_pcd_with_holes_and_a_33_value_field(tmp_path):
    header, xyz, fpfh, normals, keep = organised_fields()
    rows = np.hstack([xyz, fpfh, normals]).astype(np.float64)
    # every digit of each float (an ascii value is read as written); nan written as "nan", as PCL does
    lines = "".join(" ".join(f"{v:.17g}" for v in row) + "\n" for row in rows)
    path = tmp_path / "organised.pcd"
    path.write_bytes(pcd_header(**header, data="ascii") + lines.encode())
    check_organised(path, xyz, normals, keep)


def test_pcd_float32_and_float64_coordinates_and_integer_fields(tmp_path):
    xyz = np.array([[1.1, 2.2, 3.3], [-4.4, 5.5, 1e-3]])
    header = pcd_header(["x", "y", "z", "label", "_"], [8, 4, 8, 4, 1], ["F", "F", "F", "U", "U"], [1, 1, 1, 1, 3], 2)
    records = b"".join(struct.pack("<dfdI3B", x, y, z, 7, 0, 0, 0) for x, y, z in xyz)
    path = tmp_path / "mixed.pcd"
    path.write_bytes(header + records)
    back = read_cloud(path).points
    np.testing.assert_array_equal(back[:, [0, 2]], xyz[:, [0, 2]])  # doubles kept exactly
    np.testing.assert_array_equal(back[:, 1], xyz[:, 1].astype(np.float32).astype(np.float64))  # floats widened


@pytest.mark.parametrize("data", ["binary", "ascii"])
def test_unorganised_pcd_with_a_nan_point_is_refused(tmp_path, data):
    xyz = np.array([[0, 0, 0], [np.nan, 1, 2]], dtype=np.float32)
    body = xyz.astype("<f4").tobytes() if data == "binary" else b"0 0 0\nnan 1 2\n"
    path = tmp_path / "nan.pcd"
    path.write_bytes(pcd_header(**XYZ, width=2, data=data) + body)
    assert_error(path, "row 1 is not finite")


def test_organised_pcd_of_holes_only(tmp_path):
    path = tmp_path / "holes.pcd"
    path.write_bytes(pcd_header(**XYZ, width=2, height=2) + np.full((4, 3), np.nan, dtype="<f4").tobytes())
    assert_error(path, "no finite points")


# --------------------------------------------------------------------------- PCD written by Open3D


@pytest.fixture(scope="module")
def o3d():
    try:
        from regpipe_open3d._library import o3d  # loads libusb first, which Open3D's native library links
    except ImportError as exc:
        pytest.skip(f"the regpipe-open3d plugin (which imports Open3D) is not installed: {exc}")
    try:
        return o3d()
    except ImportError as exc:
        pytest.skip(f"Open3D cannot be imported: {exc}")


@pytest.mark.parametrize("how", ["ascii", "binary", "binary_compressed"])
def test_pcd_written_by_open3d_reads_as_open3d_reads_it(tmp_path, o3d, cloud, how):
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(cloud.points)))  # a writeable copy
    source.normals = o3d.utility.Vector3dVector(np.array(cloud.normals))
    path = tmp_path / "open3d.pcd"
    assert o3d.io.write_point_cloud(str(path), source, write_ascii=how == "ascii",
                                    compressed=how == "binary_compressed")
    assert f"\nDATA {how}\n".encode() in path.read_bytes()[:400]
    ours, theirs = read_cloud(path), o3d.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(ours.points, np.asarray(theirs.points))
    np.testing.assert_array_equal(ours.normals, np.asarray(theirs.normals))
    np.testing.assert_allclose(ours.points, cloud.points, rtol=1e-6, atol=1e-5)  # Open3D writes floats


@pytest.mark.parametrize("data", DATA)
def test_open3d_tensor_reader_reads_our_doubles_exactly(tmp_path, o3d, cloud, data):
    # (Open3D's legacy o3d.io reader misreads F 8 binary fields: write_pcd(single=True) is for it)
    path = tmp_path / "ours.pcd"
    write_pcd(path, cloud, data=data)
    theirs = o3d.t.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(theirs.point.positions.numpy(), cloud.points)
    np.testing.assert_array_equal(theirs.point.normals.numpy(), cloud.normals)


@pytest.mark.parametrize("data", DATA)
def test_single_precision_pcd_reads_in_open3d_legacy_reader(tmp_path, o3d, cloud, data):
    path = tmp_path / "single.pcd"
    write_pcd(path, cloud, data=data, single=True)
    assert b"\nSIZE 4 4 4 4 4 4\n" in path.read_bytes()[:300]
    expected = cloud.points.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(read_cloud(path).points, expected)  # exact to float32, as written
    legacy = o3d.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(np.asarray(legacy.points), expected)
    np.testing.assert_allclose(np.asarray(legacy.normals), cloud.normals, atol=1e-6)


def test_single_precision_refuses_coordinates_past_float32(tmp_path):
    with pytest.raises(InputError, match="beyond float32's range"):
        write_pcd(tmp_path / "far.pcd", PointCloud(np.array([[1e39, 0.0, 0.0]] * 3)), single=True)
    assert not (tmp_path / "far.pcd").exists()


# --------------------------------------------------------------------------- LAS and LAZ


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_round_trip_of_grid_coordinates_is_bit_exact(tmp_path, grid, suffix):
    path = tmp_path / f"cloud{suffix}"
    write_cloud(path, grid)
    back = read_cloud(path)
    assert back.points.dtype == np.float64
    assert back.points.tobytes() == grid.points.tobytes()  # bit for bit
    assert back.normals is None
    with laspy.open(path) as reader:
        np.testing.assert_array_equal(reader.header.scales, [0.001] * 3)
        assert reader.header.are_points_compressed == (suffix == ".laz")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_keeps_normals_as_extra_dimensions(tmp_path, cloud, suffix):
    original = PointCloud(np.trunc(cloud.points * 100) * 0.01, normals=cloud.normals)  # k * 0.01: on a grid
    path = tmp_path / f"cloud{suffix}"
    write_las(path, original)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points, original.points)
    np.testing.assert_array_equal(back.normals, original.normals)


def test_las_chooses_the_coarsest_exact_scale_per_axis(tmp_path):
    points = np.column_stack([np.arange(5.0), np.arange(5) * 0.1, np.arange(5) * 0.25])
    path = tmp_path / "mixed.las"
    write_las(path, PointCloud(points))
    with laspy.open(path) as reader:
        np.testing.assert_array_equal(reader.header.scales, [1.0, 0.1, 0.01])
    np.testing.assert_array_equal(read_cloud(path).points, points)


def test_las_quantises_coordinates_on_no_grid_to_a_micrometre(tmp_path, cloud):
    path = tmp_path / "any.las"
    write_las(path, cloud)
    back = read_cloud(path)
    assert np.abs(back.points - cloud.points).max() <= 0.5e-6 * (1 + 1e-9)
    assert not np.array_equal(back.points, cloud.points)  # LAS holds integers: said in write_las's docstring


def test_las_coarsens_the_scale_for_a_large_extent(tmp_path, rng):
    points = rng.uniform(0, 1e5, size=(50, 3)) + 0.123456789  # at 1e-6, 1e5 would overflow int32
    path = tmp_path / "wide.las"
    write_las(path, PointCloud(points))
    with laspy.open(path) as reader:
        scale = reader.header.scales[0]
    assert scale == 1e-4
    assert np.abs(read_cloud(path).points - points).max() <= scale / 2 * (1 + 1e-9)


def test_las_refuses_an_extent_int32_cannot_hold(tmp_path):
    wide = PointCloud([[0.0, 0.0, 0.0], [1e10 + 0.5, 0.0, 0.0]])
    with pytest.raises(InputError, match=r"wide\.las: LAS stores 32-bit integers times a scale; an extent of 1e\+10"):
        write_las(tmp_path / "wide.las", wide)
    with pytest.raises(InputError, match=r"at scale 1e-06"):
        write_las(tmp_path / "wide.las", PointCloud([[0.0, 0.0, 0.0], [1e4, 0.0, 0.0]]), scale=1e-6)
    assert not (tmp_path / "wide.las").exists()


def test_las_with_a_given_scale(tmp_path, cloud):
    path = tmp_path / "cm.las"
    write_las(path, cloud, scale=0.01)
    assert np.abs(read_cloud(path).points - cloud.points).max() <= 0.005 * (1 + 1e-9)


def test_the_cli_converts_between_the_new_formats(tmp_path, grid):
    source, target = tmp_path / "in.pcd", tmp_path / "out.laz"
    write_cloud(source, grid)
    assert main(["sample", str(source), "--sampler", "identity", "--output", str(target)]) == 0
    np.testing.assert_array_equal(read_cloud(target).points, grid.points)


# --------------------------------------------------------------------------- hostile PCD


def test_pcd_header_promising_far_more_points_than_the_file_holds(tmp_path):
    path = tmp_path / "liar.pcd"
    path.write_bytes(pcd_header(**XYZ, width=10**11) + b"\0" * 120)
    assert_error(path, "PCD header promises 100000000000 points", "the file holds 120 bytes")


def test_pcd_ascii_header_promising_more_points(tmp_path):
    path = tmp_path / "liar.pcd"
    path.write_bytes(pcd_header(**XYZ, width=10**11, data="ascii") + b"1 2 3\n")
    assert_error(path, "promises 100000000000 points")


def test_pcd_compressed_header_promising_more_points(tmp_path):
    path = tmp_path / "liar.pcd"
    points = 10**8
    path.write_bytes(pcd_header(**XYZ, width=points, data="binary_compressed")
                     + struct.pack("<II", 100, 12 * points) + b"\0" * 100)
    assert_error(path, "sizes are impossible")
    path.write_bytes(pcd_header(**XYZ, width=points, data="binary_compressed") + struct.pack("<II", 100, 4_000_000_000))
    assert_error(path, "unpacks to 4000000000 bytes")


@pytest.mark.parametrize("data", DATA)
def test_truncated_pcd(tmp_path, cloud, data):
    path = tmp_path / "cut.pcd"
    write_pcd(path, cloud, data=data)
    whole = path.read_bytes()
    path.write_bytes(whole[:len(whole) - 100])
    assert_error(path, *{"ascii": ["bad PCD data line", "columns changed from 6"], "binary": ["promises 60 points"],
                         "binary_compressed": ["truncated"]}[data])
    if data == "ascii":  # cut after a whole line: a row short
        path.write_bytes(whole[:whole.rstrip(b"\n").rindex(b"\n") + 1])
        assert_error(path, "promises 60 points of 6 values", "59 rows of 6")


def test_corrupt_compressed_pcd(tmp_path):
    path = tmp_path / "corrupt.pcd"
    path.write_bytes(pcd_header(**XYZ, width=2, data="binary_compressed") + struct.pack("<II", 6, 24) + b"\xff" * 6)
    assert_error(path, "corrupt")


@pytest.mark.parametrize("content, fragment", [
    (b"\0" * 200_000, "no DATA line in its first 65,536 bytes"),
    (b"VERSION 0.7\n" + b"# comment\n" * 10_000, "no DATA line in its first 65,536 bytes"),
    (b"VERSION 0.7\nFIELDS x y z\n", "no DATA line"),
    (bytes(range(256)) * 4, "not a PCD file"),
    (b"hello, this is not a PCD file\n", "not a PCD file (header line 1 starts with 'hello,')"),
], ids=["zeros", "endless-comments", "no-data-line", "binary", "text"])
def test_pcd_garbage(tmp_path, content, fragment):
    path = tmp_path / "garbage.pcd"
    path.write_bytes(content)
    assert_error(path, fragment)


@pytest.mark.parametrize("header, fragment", [
    (pcd_header(**XYZ, width=2, data="zip"), "unknown PCD DATA kind 'zip'"),
    (pcd_header(["x", "y"], [4, 4], ["F", "F"], [1, 1], 2), "lacks field z"),
    (pcd_header(["a", "b", "c"], [4, 4, 4], ["F", "F", "F"], [1, 1, 1], 2), "lacks fields x, y, z"),
    (pcd_header(**XYZ, width=0), "holds no points"),
    (pcd_header(**XYZ, width=2, points=3), "POINTS 3 but WIDTH x HEIGHT is 2 x 1"),
    (pcd_header(["x", "y", "z"], [4, 4, 2], ["F", "F", "F"], [1, 1, 1], 2), "TYPE F SIZE 2"),
    (pcd_header(["x", "y", "z"], [4, 4], ["F", "F", "F"], [1, 1, 1], 2), "of one length"),
    (pcd_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], [1, 2, 1], 2), "COUNT 1"),
    (pcd_header(**XYZ, width=-2), "one whole number for WIDTH"),
], ids=["data-kind", "no-z", "no-xyz", "zero-points", "points-mismatch", "bad-type", "lengths", "count", "width"])
def test_pcd_bad_header(tmp_path, header, fragment):
    path = tmp_path / "bad.pcd"
    path.write_bytes(header + b"\0" * 24)
    assert_error(path, fragment)


def test_pcd_ascii_bad_value(tmp_path):
    path = tmp_path / "bad.pcd"
    path.write_bytes(pcd_header(**XYZ, width=2, data="ascii") + b"1 2 3\n4 five 6\n")
    assert_error(path, "bad PCD data line")


@pytest.mark.parametrize("suffix", [".pcd", ".las", ".laz"])
def test_empty_file(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    assert_error(path, "the file is empty")


# --------------------------------------------------------------------------- hostile LAS


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_not_a_las_file(tmp_path, suffix):
    path = tmp_path / f"fake{suffix}"
    path.write_bytes(b"hello, this is not a LAS file\n")
    assert_error(path, "not a LAS file")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_truncated_las(tmp_path, grid, suffix):
    path = tmp_path / f"cut{suffix}"
    write_cloud(path, grid)
    whole = path.read_bytes()
    path.write_bytes(whole[:len(whole) - 30 * 7])  # whole records short (format 6 takes 30 bytes)
    assert_error(path)


def test_las_header_promising_far_more_points(tmp_path, grid):
    path = tmp_path / "liar.las"
    write_cloud(path, grid)
    data = bytearray(path.read_bytes())
    data[247:255] = struct.pack("<Q", 10**12)  # LAS 1.4: the 64-bit point count
    path.write_bytes(bytes(data))
    assert_error(path, "the header promises 1000000000000 points")


def test_las_garbage_after_the_signature(tmp_path):
    path = tmp_path / "garbage.las"
    path.write_bytes(b"LASF" + bytes(300))
    assert_error(path, "not a readable LAS file: version 0.0")


def patched(path: Path, *fields: tuple[int, str, int]) -> Path:
    """The file with each (offset, struct format, value) field overwritten."""
    data = bytearray(path.read_bytes())
    for at, fmt, value in fields:
        struct.pack_into(fmt, data, at, value)
    path.write_bytes(bytes(data))
    return path


def laszip_vlr(path: Path) -> int:
    """Where the LASzip VLR's body starts in a file regpipe wrote (the first VLR)."""
    header_size = struct.unpack_from("<H", path.read_bytes(), 94)[0]
    return header_size + 54


@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.parametrize("count", [2**32 - 1, 1_069_128_089])
def test_a_vlr_count_the_file_cannot_hold(tmp_path, grid, suffix, count):
    path = tmp_path / f"vlrs{suffix}"
    write_cloud(path, grid)
    patched(path, (100, "<I", count))  # laspy looped reading records that are not there, memory growing
    assert_error(path, f"the header promises {count} VLRs")


def test_a_vlr_longer_than_the_space_before_the_points(tmp_path, grid):
    path = tmp_path / "vlr.laz"
    write_cloud(path, grid)
    assert_error(patched(path, (laszip_vlr(path) - 54 + 20, "<H", 60000)),
                 "VLR 1 of 1 (60000 bytes) runs past the start of the point data")


@pytest.mark.parametrize("field, value, fragment", [
    ((94, "<H"), 100, "a header size of 100 bytes is less than LAS 1.4's 375"),
    ((96, "<I"), 2**32 - 1, "the point data starts at byte 4294967295"),
    ((104, "<B"), 0x8F, "point data format 15"),
    ((105, "<H"), 12, "a point record of 12 bytes is less than format 6's 30"),
    ((235, "<Q"), 2**62, "the extended VLRs start at byte 4611686018427387904"),
], ids=["header-size", "point-offset", "format", "record", "evlr-start"])
def test_las_header_fields_beyond_the_file(tmp_path, grid, field, value, fragment):
    path = tmp_path / "liar.las"
    write_cloud(path, grid)
    fields = [(*field, value)] + ([(243, "<I", 1)] if field[0] == 235 else [])
    assert_error(patched(path, *fields), fragment)


def test_an_extended_vlr_count_the_file_cannot_hold(tmp_path, grid):
    path = tmp_path / "evlrs.las"
    write_cloud(path, grid)
    size = path.stat().st_size
    assert_error(patched(path, (235, "<Q", size - 100), (243, "<I", 2**32 - 1)), "4294967295 extended VLRs")


@pytest.mark.parametrize("table, fragment", [
    (2**62, "the LAZ chunk table is at byte 4611686018427387904, outside the file's point data"),
    (100, "the LAZ chunk table is at byte 100"),
], ids=["past-the-end", "before-the-points"])
def test_laz_chunk_table_outside_the_file(tmp_path, grid, table, fragment):
    path = tmp_path / "chunks.laz"
    write_cloud(path, grid)
    point_offset = struct.unpack_from("<I", path.read_bytes(), 96)[0]
    assert_error(patched(path, (point_offset, "<q", table)), fragment)


def test_laz_chunk_table_counting_two_billion_chunks(tmp_path, grid):
    # the count that made lazrs allocate 31 GB and abort the process
    path = tmp_path / "chunks.laz"
    write_cloud(path, grid)
    data = path.read_bytes()
    table = struct.unpack_from("<q", data, struct.unpack_from("<I", data, 96)[0])[0]
    assert_error(patched(path, (table + 4, "<I", 1_977_124_499)), "counts 1977124499 chunks, the point data holds "
                                                                  "from 1 to 1")


def test_laz_of_variable_chunks_without_a_chunk_table(tmp_path, grid):
    # lazrs panics on these (PDAL publishes one); a file whose writer never wrote its chunk table
    path = tmp_path / "unfinished.laz"
    write_cloud(path, grid)
    point_offset = struct.unpack_from("<I", path.read_bytes(), 96)[0]
    patched(path, (laszip_vlr(path) + 12, "<I", 0xFFFFFFFF), (point_offset, "<q", -1))
    assert_error(path, "its LAZ chunks vary in size but the chunk table is missing")


@pytest.mark.parametrize("field, value, fragment", [
    (32, 7, "the LASzip VLR lists 7 items"),
    (34 + 2, 31, "the LASzip items make up 31-byte points, the header says 30"),
    (12, 0, "a LASzip chunk size of 0"),
], ids=["item-count", "item-size", "chunk-size"])
def test_laszip_vlr_that_does_not_describe_the_points(tmp_path, grid, field, value, fragment):
    path = tmp_path / "items.laz"
    write_cloud(path, grid)
    assert_error(patched(path, (laszip_vlr(path) + field, "<H" if field != 12 else "<I", value)), fragment)


def test_a_laz_decoder_crash_is_one_line(tmp_path, grid):
    # A chunk's first layer claims 2 GB: lazrs's allocation fails under the child's memory limit and the
    # allocator aborts the child (in-process, this killed the command)
    path = tmp_path / "crash.laz"
    write_cloud(path, grid)
    point_offset = struct.unpack_from("<I", path.read_bytes(), 96)[0]
    # the first chunk: the first point raw (30 bytes), a u32 point count, then each layer's u32 byte count
    patched(path, (point_offset + 8 + 30 + 4, "<I", 2**31))
    assert_error(path, "the LAZ decoder crashed (SIGABRT) on this file, which is corrupt or needs more than its "
                       "1.0 GB memory budget (memory allocation of 2147483648 bytes failed)")


def test_a_rust_panic_in_the_laz_decoder_is_one_line(tmp_path, grid):
    # lazrs raises pyo3's PanicException, a BaseException, for this corrupt layer size
    path = tmp_path / "panic.laz"
    write_cloud(path, grid)
    point_offset = struct.unpack_from("<I", path.read_bytes(), 96)[0]
    patched(path, (point_offset + 8 + 70, "<I", 2**32 - 1))
    assert_error(path, "cannot decode (index out of bounds")


def test_las_of_zero_points(tmp_path):
    path = tmp_path / "none.las"
    laspy.create(point_format=6, file_version="1.4").write(str(path))
    assert_error(path, "holds no points")


def test_laz_without_lazrs_says_what_to_install(tmp_path, grid, monkeypatch):
    path = tmp_path / "cloud.laz"
    write_cloud(path, grid)
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "lazrs" else find_spec(name, *a))
    assert_error(path, "pip install lazrs")
    with pytest.raises(InputError, match=r"out\.laz: LAZ files need the lazrs backend: pip install lazrs"):
        write_cloud(tmp_path / "out.laz", grid)


@pytest.mark.parametrize("suffix", [".pcd", ".las", ".laz"])
def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch, grid, suffix):
    from regpipe import files

    path = tmp_path / f"cloud{suffix}"
    write_cloud(path, grid)
    before = path.read_bytes()

    def fsync(fd):  # a full disk, as filesystems with delayed allocation report it
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files.os, "fsync", fsync)
    with pytest.raises(InputError, match=rf"cloud\{suffix}: cannot write \(No space left on device\)"):
        write_cloud(path, PointCloud(grid.points[:5]))
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == [path.name]


FILLED_DISK = """
import resource, signal, sys
import numpy as np
from regpipe import InputError, PointCloud, write_cloud
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # past the limit, a write fails with EFBIG instead of a signal
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
try:
    write_cloud(sys.argv[1], PointCloud(np.random.default_rng(0).normal(size=(20000, 3))))
except InputError as exc:
    print(exc)
"""


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_a_disk_that_fills_while_lazrs_compresses_is_said_as_for_las(tmp_path, suffix):
    # a file-size limit fails the writes past 4 kB as a full disk would: through lazrs's own writes that came
    # back as "LazrsError: Failed to call write" (an internal error, exit 1)
    import subprocess
    import sys

    path = tmp_path / f"cloud{suffix}"
    done = subprocess.run([sys.executable, "-c", FILLED_DISK, str(path)], capture_output=True, text=True, timeout=120)
    assert done.stdout == f"{path}: cannot write (File too large)\n", (done.stdout, done.stderr)
    assert not list(tmp_path.iterdir())
