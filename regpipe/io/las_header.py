"""What a LAS or LAZ file's header promises, checked against the file's size before laspy decodes a byte of it.

laspy and its native LAZ decoder trust the header: a VLR count of 2^32 - 1 loops reading records that are not there,
a LAZ chunk table claiming two billion chunks allocates 31 GB (and the allocator aborts the process), a chunk table
offset past the end reads gigabytes.  Every count, size and offset here is bounded by the bytes the file holds, so a
lying file is one InputError naming the field, and what laspy is then asked to decode fits in the file.

The layouts are those of the ASPRS LAS 1.0-1.4 specifications and of the LASzip VLR (user "laszip encoded",
record 22204).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

import attrs

from regpipe.errors import InputError

#: Fixed header size of LAS 1.0-1.4 by minor version: 1.3 adds the waveform offset, 1.4 the EVLRs and 64-bit counts.
HEADER_SIZES = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375}
#: Smallest record of each point data format (0-10); a record may carry extra bytes beyond it.
RECORD_SIZES = (20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67)
VLR_HEADER = 54
EVLR_HEADER = 60
LASZIP_USER, LASZIP_RECORD = b"laszip encoded", 22204
VARIABLE_CHUNKS = 0xFFFFFFFF  # the LASzip chunk size of a file whose chunks each hold their own count (COPC)
CHUNKED_COMPRESSORS = (2, 3)  # pointwise-chunked (LAS <= 1.3 formats) and layered-chunked (1.4 formats)
LAZ_RATIO = 4096  # a LAZ point takes far more than 1/4096 of its record: a larger claim is a lie


def _unpack(stream: BinaryIO, at: int, fmt: str) -> tuple:
    stream.seek(at)
    data = stream.read(struct.calcsize(fmt))
    return struct.unpack(fmt, data)


@attrs.frozen
class LasLayout:
    """What a checked header says the points are: how many, bytes per record, and whether LAZ compresses them."""

    points: int
    record_size: int
    compressed: bool

    @property
    def decoded_bytes(self) -> int:
        return self.points * self.record_size


def check_header(path: Path, stream: BinaryIO, size: int) -> LasLayout:
    """The layout of a LAS/LAZ file of ``size`` bytes; a header whose counts, sizes or offsets do not fit in the
    file is an InputError naming the field."""
    def refuse(what: str):
        raise InputError(f"{path}: not a readable LAS file: {what}")

    if size < HEADER_SIZES[0]:
        refuse(f"{size} bytes is shorter than a LAS header ({HEADER_SIZES[0]} bytes)")
    major, minor = _unpack(stream, 24, "<BB")
    if major != 1 or minor not in HEADER_SIZES:
        refuse(f"version {major}.{minor} (LAS 1.0 to 1.4 are known)")
    header_size, point_offset, vlr_count, point_format, record_size, legacy_count = _unpack(stream, 94, "<HIIBHI")
    if header_size < HEADER_SIZES[minor]:
        refuse(f"a header size of {header_size} bytes is less than LAS 1.{minor}'s {HEADER_SIZES[minor]}")
    if not header_size <= point_offset <= size:
        refuse(f"the point data starts at byte {point_offset}, outside the {header_size} to {size} bytes that follow "
               "the header")
    compressed, point_format = bool(point_format & 0x80), point_format & 0x3F  # LAZ sets the top bits
    if point_format >= len(RECORD_SIZES):
        refuse(f"point data format {point_format} (0 to {len(RECORD_SIZES) - 1} are known)")
    if record_size < RECORD_SIZES[point_format]:
        refuse(f"a point record of {record_size} bytes is less than format {point_format}'s "
               f"{RECORD_SIZES[point_format]}")
    counts = [legacy_count]
    evlr_start = evlr_count = 0
    if minor >= 4:
        evlr_start, evlr_count, count64 = _unpack(stream, 235, "<QIQ")
        counts.append(count64)
    point_bytes = max(counts) * record_size
    if point_bytes > (LAZ_RATIO if compressed else 1) * (size - point_offset):
        refuse(f"the header promises {max(counts)} points ({point_bytes} bytes{', compressed' if compressed else ''}), "
               f"the file holds {size - point_offset} bytes of point data")

    if vlr_count * VLR_HEADER > point_offset - header_size:
        refuse(f"the header promises {vlr_count} VLRs, the {point_offset - header_size} bytes before the point data "
               f"hold at most {(point_offset - header_size) // VLR_HEADER}")
    laszip = None
    at = header_size
    for number in range(vlr_count):
        user, record, length = _unpack(stream, at + 2, "<16sHH")
        end = at + VLR_HEADER + length
        if end > point_offset:
            refuse(f"VLR {number + 1} of {vlr_count} ({length} bytes) runs past the start of the point data")
        if user.rstrip(b"\0") == LASZIP_USER and record == LASZIP_RECORD:
            laszip = (at + VLR_HEADER, length)
        at = end

    if evlr_count:
        if not point_offset <= evlr_start <= size:
            refuse(f"the extended VLRs start at byte {evlr_start}, outside the file ({size} bytes)")
        if evlr_count * EVLR_HEADER > size - evlr_start:
            refuse(f"the header promises {evlr_count} extended VLRs, the {size - evlr_start} bytes after byte "
                   f"{evlr_start} hold at most {(size - evlr_start) // EVLR_HEADER}")
        at = evlr_start
        for number in range(evlr_count):
            (length,) = _unpack(stream, at + 20, "<Q")
            if length > size - at - EVLR_HEADER:
                refuse(f"extended VLR {number + 1} of {evlr_count} ({length} bytes) runs past the end of the file")
            at += EVLR_HEADER + length

    if compressed:
        if laszip is None:
            refuse("the points are compressed (LAZ) but the file has no LASzip VLR")
        _check_laszip(path, stream, size, laszip, record_size, point_offset, max(counts), refuse)
    return LasLayout(max(counts), record_size, compressed)


def _check_laszip(path, stream, size, laszip, record_size, point_offset, count, refuse) -> None:
    """The LASzip VLR's items must make up the point record, and its chunk table must lie in the file and count no
    more chunks than the point data could hold."""
    at, length = laszip
    if length < 34:
        refuse(f"the LASzip VLR holds {length} bytes, less than its 34-byte header")
    compressor, chunk_size, item_count = _unpack(stream, at, "<H10xI16xH")
    if length != 34 + 6 * item_count:
        refuse(f"the LASzip VLR lists {item_count} items in {length} bytes (it takes {34 + 6 * item_count})")
    stream.seek(at + 34)
    items = struct.unpack(f"<{3 * item_count}H", stream.read(6 * item_count))
    item_bytes = sum(items[1::3])
    if item_bytes != record_size:
        refuse(f"the LASzip items make up {item_bytes}-byte points, the header says {record_size}")
    if chunk_size == 0:
        refuse("a LASzip chunk size of 0")
    if compressor not in CHUNKED_COMPRESSORS or count == 0:
        return
    if point_offset + 8 > size:
        refuse("the LAZ point data is too short to hold its chunk table's offset")
    (table,) = _unpack(stream, point_offset, "<q")
    if table == -1:  # the writer never came back to fill it in
        if chunk_size == VARIABLE_CHUNKS:
            refuse("its LAZ chunks vary in size but the chunk table is missing (the file was not finished)")
        return
    if not point_offset + 8 <= table <= size - 8:
        refuse(f"the LAZ chunk table is at byte {table}, outside the file's point data (bytes {point_offset + 8} to "
               f"{size - 8})")
    version, chunks = _unpack(stream, table, "<II")
    if version != 0:
        refuse(f"LAZ chunk table version {version} (0 is known)")
    most = table - point_offset - 8  # every chunk takes at least a byte
    if chunk_size != VARIABLE_CHUNKS:
        most = min(most, -(-count // chunk_size))
    if chunks > most or chunks == 0:
        refuse(f"the LAZ chunk table counts {chunks} chunks, the point data holds from 1 to {most}")
