"""regpipe's readers on the files other projects publish, each compared point for point with a reference reader.

    python benchmarks/readers_real.py [--data DIR] [--markdown OUT.md]
    REGPIPE_REAL_DATA=/path/to/shared/data/real python benchmarks/readers_real.py

DIR (default: $REGPIPE_REAL_DATA, else the repository's sibling ../shared/data/real) holds readers/laspy,
readers/pcl, readers/trimesh and libpointmatcher-scans (see its README.md for where each file comes from).  Every
file in those folders is read with ``regpipe.read_cloud`` and with a reference:

- PLY and PCD: Open3D's ``o3d.io.read_point_cloud`` (NaN and infinite points removed, as regpipe drops an organised
  cloud's holes);
- LAS and LAZ: laspy (``laspy.read``: x y z, the integers times the header's scales plus its offsets);
- legacy VTK: Open3D has no reader for it, so an independent parse written here (the numbers after the POINTS line,
  Python's ``float`` on each), checked against the count on the POINTS line.

The verdict is ``equal`` when both hold the same number of points and every coordinate agrees to float32 rounding
(within one float32 spacing of the larger of the two values: plyfile, regpipe's PLY parser, reads ASCII PLY float
properties as float32, Open3D as doubles); ``refused: REASON`` when regpipe refuses the file (its one-line message, less
the path); ``differs`` otherwise.  Files that are not clouds (libpointmatcher's .ref_trans 4 x 4 matrices) get one
row.  Prints the markdown table (and writes it to OUT.md when asked); exits 1 when any file differs.
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import contextlib
import os
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's regpipe, whatever is installed
FOLDERS = ("readers/laspy", "readers/pcl", "readers/trimesh", "libpointmatcher-scans")


def default_data() -> Path:
    return Path(os.environ.get("REGPIPE_REAL_DATA") or ROOT.parent / "shared" / "data" / "real")


def open3d_points(path: Path) -> np.ndarray:
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.io.read_point_cloud(str(path), remove_nan_points=True, remove_infinite_points=True)
    return np.asarray(cloud.points, dtype=np.float64)


def laspy_points(path: Path) -> np.ndarray:
    import laspy

    las = laspy.read(path)
    return np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])


def vtk_points(path: Path) -> np.ndarray:
    """The POINTS of an ASCII legacy VTK file, parsed independently of regpipe.io.vtk: the words after the POINTS
    line, three numbers a point, as many points as that line says."""
    words = path.read_text(encoding="ascii").split()
    at = next(i for i, w in enumerate(words) if w.upper() == "POINTS")
    count = int(words[at + 1])
    values = [float(w) for w in words[at + 3: at + 3 + 3 * count]]
    if len(values) != 3 * count:
        raise ValueError(f"POINTS promises {count} points, the file holds {len(values) // 3}")
    return np.array(values).reshape(count, 3)


REFERENCES = {".ply": ("Open3D", open3d_points), ".pcd": ("Open3D", open3d_points), ".las": ("laspy", laspy_points),
              ".laz": ("laspy", laspy_points), ".vtk": ("text parse", vtk_points)}


def agree(ours: np.ndarray, theirs: np.ndarray) -> tuple[bool, float]:
    """Whether two N x 3 arrays agree to float32 rounding, and their largest difference."""
    if not len(ours):
        return True, 0.0
    difference = np.abs(ours - theirs)
    scale = np.spacing(np.maximum(np.abs(ours), np.abs(theirs)).astype(np.float32)).astype(np.float64)
    return bool((difference <= scale).all()), float(difference.max())


def is_transform(path: Path) -> bool:
    try:
        return np.loadtxt(path, ndmin=2).shape == (4, 4)
    except (ValueError, UnicodeDecodeError):
        return False


@contextlib.contextmanager
def quiet():
    """Silence what a reference prints, C libraries' own output included (Open3D's RPly writes to file 2)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)


def compare(path: Path) -> dict:
    import regpipe

    row = {"file": path, "ours": None, "theirs": None, "difference": None}
    try:
        ours = regpipe.read_cloud(path).points
    except regpipe.InputError as exc:
        ours, row["verdict"] = None, "refused: " + str(exc).replace(f"{path}: ", "", 1)
    else:
        row["ours"] = len(ours)
    name, reference = REFERENCES.get(path.suffix.lower(), (None, None))
    if reference is None:
        row.setdefault("verdict", "differs: no reference reader for this suffix")
        return row
    row["reference"] = name
    try:
        with quiet():
            theirs = reference(path)
        row["theirs"] = len(theirs)
    except Exception as exc:  # the reference refuses the file
        row["theirs_error"] = " ".join(str(exc).split())[:80] or type(exc).__name__
        if ours is not None:
            row["verdict"] = f"differs: {name} refuses it ({row['theirs_error']})"
        return row
    if ours is None:
        return row
    if len(ours) != len(theirs):
        row["verdict"] = "differs: point counts"
        return row
    equal, row["difference"] = agree(ours, theirs)
    row["verdict"] = "equal" if equal else "differs"
    return row


def walk(data: Path) -> list[dict]:
    rows = []
    for folder in FOLDERS:
        files = sorted(p for p in (data / folder).iterdir() if p.is_file())
        others = [p for p in files if p.suffix.lower() == ".ref_trans"]
        rows += [compare(p) for p in files if p not in others]
        if others:
            matrices = sum(is_transform(p) for p in others)
            rows.append({"file": data / folder / "icp_data_*.ref_trans", "ours": None, "theirs": None,
                         "difference": None, "count": len(others),
                         "verdict": f"not a cloud: {matrices} of {len(others)} files are 4 x 4 text transforms "
                                    "(libpointmatcher's reference ICP results), not clouds"})
    return rows


def table(rows: list[dict], data: Path) -> str:
    lines = ["| file | points regpipe | points reference | max abs difference | verdict |", "|---|---|---|---|---|"]
    for row in rows:
        theirs = "-" if row["theirs"] is None else f"{row['theirs']:,} ({row['reference']})"
        if row.get("theirs_error"):
            theirs = f"{row['reference']} refuses it"
        difference = "-" if row["difference"] is None else f"{row['difference']:.3g}"
        name = row["file"].relative_to(data).as_posix()
        if row.get("count"):
            name += f" ({row['count']} files)"
        verdict = row["verdict"].replace("|", "\\|")
        ours = "-" if row["ours"] is None else f"{row['ours']:,}"
        lines.append(f"| {name} | {ours} | {theirs} | {difference} | {verdict} |")
    return "\n".join(lines)


def summary(rows: list[dict]) -> str:
    kinds = {"equal": 0, "refused": 0, "differs": 0, "not a cloud": 0}
    for row in rows:
        kind = next(k for k in kinds if row["verdict"].startswith(k))
        kinds[kind] += row.get("count", 1)
    return (f"{sum(kinds.values())} files: {kinds['equal']} equal, {kinds['refused']} refused, "
            f"{kinds['differs']} differ, {kinds['not a cloud']} not clouds")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=None, help="the real-data folder (default: $REGPIPE_REAL_DATA "
                        "or ../shared/data/real beside the repository)")
    parser.add_argument("--markdown", type=Path, help="also write the table and summary to this file")
    args = parser.parse_args(argv)
    data = args.data or default_data()
    missing = [f for f in FOLDERS if not (data / f).is_dir()]
    if missing:
        print(f"readers_real: {data} lacks {', '.join(missing)} (set REGPIPE_REAL_DATA or --data)", file=sys.stderr)
        return 2
    rows = walk(data)
    text = table(rows, data) + "\n\n" + summary(rows) + "\n"
    print(text, end="")
    if args.markdown:
        args.markdown.write_text(text)
    return 1 if any(re.match("differs", row["verdict"]) for row in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
