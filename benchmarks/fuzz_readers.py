"""Hostile files for the readers: corrupt published files byte by byte and read each in a child process.

Each case is read by ``regpipe.io.read_cloud`` in a forked child with an address-space limit and a timeout, and
sorted by what happened: ``ok`` (a cloud), ``refused`` (an InputError: the one-line error a user sees), or a
failure: ``raised`` (any other exception: a traceback for the user), ``killed`` (a signal: SIGABRT, SIGSEGV, the
memory limit), ``hung`` (past the timeout).  A reader is sound when every case is ok or refused.

    python benchmarks/fuzz_readers.py                       # 3,000 LAZ and 1,000 LAS cases from laspy's files
    python benchmarks/fuzz_readers.py --cases 300 --suffix .laz --show 5

Mutations: a few random bytes anywhere, a random byte inside the header and VLRs, one of the header's or the
LAZ VLR's integer fields set to an extreme (0, -1, 2^31, 2^32 - 1, 2^62, ...), and truncation.
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import resource
import signal
import struct
import sys
import tempfile
import time
from pathlib import Path

SOURCES = Path(os.environ.get("REGPIPE_REAL_DATA", Path(__file__).resolve().parents[2] / "shared" / "data" / "real"))
EXTREMES = (0, 1, 0xFF, 0xFFFF, 2**31 - 1, 2**31, 2**32 - 1, 2**62, 2**63 - 1, 2**64 - 1)
# (offset, struct format) of the LAS header's integers: header size, point offset, VLR count, format, record length,
# legacy count; 1.3's waveform start; 1.4's EVLR start and count, point count.
HEADER_FIELDS = ((94, "<H"), (96, "<I"), (100, "<I"), (104, "<B"), (105, "<H"), (107, "<I"),
                 (227, "<Q"), (235, "<Q"), (243, "<I"), (247, "<Q"))


def _laszip_fields(data: bytes) -> list[tuple[int, str]]:
    """Integer fields of the LAZ VLR (chunk size, item count and sizes) and the chunk table offset."""
    header_size, offset, count = struct.unpack_from("<HII", data, 94)
    fields, at = [], header_size
    for _ in range(min(count, 64)):
        if at + 54 > len(data):
            break
        user, record, length = data[at + 2:at + 18].rstrip(b"\0"), *struct.unpack_from("<HH", data, at + 18)
        if user == b"laszip encoded" and record == 22204:
            body = at + 54
            fields += [(body + 12, "<I"), (body + 16, "<q"), (body + 24, "<q"), (body + 32, "<H")]
            fields += [(body + 34 + 6 * i + 2, "<H") for i in range(min(struct.unpack_from("<H", data, body + 32)[0], 16))]
        at += 54 + length
    if offset + 8 <= len(data):
        fields.append((offset, "<q"))  # the chunk table's offset, first in the point data
    return fields


def mutate(data: bytes, rng: random.Random) -> bytes:
    out = bytearray(data)
    kind = rng.randrange(4)
    if kind == 0:  # a few bytes anywhere
        for _ in range(rng.randint(1, 8)):
            out[rng.randrange(len(out))] = rng.randrange(256)
    elif kind == 1:  # a byte in the header or VLRs
        end = min(len(out), struct.unpack_from("<I", data, 96)[0] + 8)
        for _ in range(rng.randint(1, 3)):
            out[rng.randrange(end)] = rng.randrange(256)
    elif kind == 2:  # an integer field at an extreme
        at, fmt = rng.choice(HEADER_FIELDS + tuple(_laszip_fields(data)))
        size = struct.calcsize(fmt)
        if at + size <= len(out):
            value = rng.choice(EXTREMES) % (1 << (8 * size))
            out[at:at + size] = value.to_bytes(size, "little")
    else:  # truncated
        del out[rng.randrange(1, len(out)):]
    return bytes(out)


def read_in_child(path: Path, memory: int, timeout: float) -> tuple[str, str]:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: read, report one line, leave without cleanup
        os.close(read)
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
        from regpipe.errors import InputError
        from regpipe.io import read_cloud
        try:
            cloud = read_cloud(path)
            outcome = f"ok {len(cloud)} points"
        except InputError as exc:
            outcome = f"refused {exc}"
        except BaseException as exc:  # noqa: BLE001 - sorting what escapes is the point
            outcome = f"raised {type(exc).__module__}.{type(exc).__name__}: {exc}"
        os.write(write, outcome.encode()[:4000])
        os._exit(0)
    os.close(write)
    deadline = time.monotonic() + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            os.close(read)
            return "hung", f"past {timeout:g} s"
        time.sleep(0.005)
    text = os.read(read, 4096).decode(errors="replace")
    os.close(read)
    if os.WIFSIGNALED(status):
        return "killed", signal.Signals(os.WTERMSIG(status)).name
    if not text:
        return "killed", f"exit {os.WEXITSTATUS(status)} without a word"
    kind, _, detail = text.partition(" ")
    return kind, detail


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=None, help="cases per suffix (3,000 LAZ, 1,000 LAS)")
    parser.add_argument("--suffix", choices=(".las", ".laz"), action="append", help="only these (repeatable)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--memory-gb", type=float, default=2.0, help="address-space limit of each child")
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds a read may take")
    parser.add_argument("--show", type=int, default=3, help="examples shown per failure kind")
    parser.add_argument("--keep", type=Path, help="copy failing cases into this folder")
    args = parser.parse_args(argv)
    import laspy  # noqa: F401 - imported once here, so that every forked child has it
    rng = random.Random(args.seed)
    folder = SOURCES / "readers" / "laspy"
    failures = 0
    for suffix in args.suffix or [".laz", ".las"]:
        sources = sorted(p for p in folder.iterdir() if p.suffix == suffix)
        cases = args.cases or (3000 if suffix == ".laz" else 1000)
        tally, examples = collections.Counter(), collections.defaultdict(list)
        start = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            for case in range(cases):
                source = rng.choice(sources)
                path = Path(tmp) / f"case{case}{suffix}"
                path.write_bytes(mutate(source.read_bytes(), rng))
                kind, detail = read_in_child(path, int(args.memory_gb * 2**30), args.timeout)
                tally[kind] += 1
                if kind not in ("ok", "refused"):
                    examples[kind].append(f"{source.name} case {case}: {detail[:300]}")
                    if args.keep:
                        args.keep.mkdir(parents=True, exist_ok=True)
                        (args.keep / path.name).write_bytes(path.read_bytes())
                path.unlink()
        bad = sum(n for k, n in tally.items() if k not in ("ok", "refused"))
        failures += bad
        print(f"{suffix}: {cases} cases from {len(sources)} files in {time.perf_counter() - start:.0f} s: "
              + ", ".join(f"{k} {n}" for k, n in sorted(tally.items())))
        for kind, lines in sorted(examples.items()):
            for line in lines[:args.show]:
                print(f"  {kind}: {line}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
