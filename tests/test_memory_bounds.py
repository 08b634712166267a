"""Sizes that come from files and parameters are checked against the memory there is before they are allocated
(issue 26, item 7): each case runs in a child process whose address space is limited to 2 GB, as the sweep that
found them ran its cases; before, each one needed more and died of it."""

import struct
import subprocess
import sys
import textwrap

import pytest

from regpipe import memory

LIMITED = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
from regpipe import InputError
try:
{body}
except InputError as exc:
    print("refused:", exc)
except MemoryError:
    print("MemoryError")
"""


def in_a_2gb_child(body: str) -> str:
    code = LIMITED.format(body=textwrap.indent(textwrap.dedent(body), "    "))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    return done.stdout.strip()


def test_available_memory_counts_an_address_space_limit():
    said = in_a_2gb_child("""
        from regpipe import memory
        free = memory.available_bytes()
        print("ok" if 0 < free < 2 << 30 else f"wrong: {free}")
    """)
    assert said == "ok"


def test_a_size_past_what_is_available_is_one_line():
    with pytest.raises(Exception, match=r"^the thing needs 1\.07e\+09 GB, more than the [0-9.e+]+ GB of memory "
                                        r"available$"):
        memory.check_fits(2**60, "the thing")
    memory.check_fits(1024, "a kilobyte")  # fits anywhere


def test_a_binary_compressed_pcd_that_unpacks_past_the_memory_budget(tmp_path):
    # 14 MB of LZF that says it unpacks to 1.2 GB (within LZF's 90-fold bound): 100 million points of x y z
    points = 100_000_000
    header = (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {points}\nHEIGHT 1\n"
              f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA binary_compressed\n").encode()
    packed = 14_000_000
    path = tmp_path / "big.pcd"
    path.write_bytes(header + struct.pack("<II", packed, 12 * points) + bytes(packed))
    said = in_a_2gb_child(f"""
        from regpipe import read_cloud
        read_cloud({str(path)!r})
    """)
    assert said.startswith(f"refused: {path}: decoding its binary_compressed data needs 5.59 GB, more than the "), said


@pytest.mark.slow  # FPFH on the Bunny's scans
def test_fpfh_neighbours_past_the_memory_budget():
    # every one of 20,000-odd points the neighbour of every other: 16 bytes a pair
    said = in_a_2gb_child("""
        from regpipe import Pipeline, datasets
        s, t = (datasets.load(f"stanford-bunny-scans/{n}") for n in ("bun045", "bun000"))
        Pipeline(coarse="fpfh-ransac(voxel_size=0.0008, feature_neighbours=1000000)").run(s, t)
    """)
    assert said.startswith("refused: FPFH over ") and "neighbours each (normal_neighbours, feature_neighbours) " \
                                                     "needs" in said, said


@pytest.mark.slow  # Open3D's FPFH and small_gicp's covariances on the Bunny's scans
@pytest.mark.parametrize("spec", ["open3d-fpfh-ransac(normal_max_nn=2147483647, feature_max_nn=2147483647)",
                                  "small-gicp-gicp(num_neighbors=2147483647)"])
def test_adapters_neighbour_counts_past_the_points_run_in_bounded_memory(spec):
    pytest.importorskip("open3d" if "open3d" in spec else "small_gicp")
    part = "coarse" if "ransac" in spec else "registrar"
    said = in_a_2gb_child(f"""
        from regpipe import Pipeline, datasets
        s, t = (datasets.load(f"stanford-bunny-scans/{{n}}") for n in ("bun045", "bun000"))
        report = Pipeline(sampler="random(n=1500)", **{{{part!r}: {spec!r}}}).run(s, t)
        print("ran:", report.result.stop_reason)
    """)
    assert said.startswith("ran: "), said
