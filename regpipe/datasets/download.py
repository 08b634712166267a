"""Fetching a dataset file: download, unpack one member, check its sha256, then cache it.

Nothing becomes a cached file until its checksum matched: the download and
the unpacked member are written to temporary files in the cache folder and
moved into place only at the end.  Only the one named archive member is read,
and it is written to a path regpipe chooses, so no archive entry can write
outside the cache.
"""

from __future__ import annotations

import gzip
import hashlib
import http.client
import os
import shutil
import tarfile
import tempfile
import urllib.error
import urllib.request
from pathlib import Path, PurePosixPath

import attrs

from regpipe.errors import DatasetError

CHUNK = 1 << 20


@attrs.frozen
class Download:
    """Where a dataset file comes from and the checksums that vouch for it.

    ``archive`` is None (the URL is the file), ``"gz"`` or ``"tar.gz"``
    (then ``member`` names the file inside).  At least one of
    ``archive_sha256`` (of the bytes downloaded) and ``sha256`` (of the
    final file) must be pinned.
    """

    url: str
    sha256: str | None = None
    archive_sha256: str | None = None
    archive: str | None = attrs.field(default=None, validator=attrs.validators.in_((None, "gz", "tar.gz")))
    member: str | None = None

    def __attrs_post_init__(self) -> None:
        if self.sha256 is None and self.archive_sha256 is None:
            raise ValueError(f"download {self.url}: pin sha256 or archive_sha256")
        if (self.archive == "tar.gz") != (self.member is not None):
            raise ValueError(f"download {self.url}: a tar.gz archive needs a member, and only it")


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while block := stream.read(CHUNK):
            digest.update(block)
    return digest.hexdigest()


def fetch(download: Download, destination: Path, *, progress: bool = False, timeout: float = 60.0) -> Path:
    """Download ``download`` to ``destination`` (atomically); returns the path."""
    destination.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=destination.parent, prefix=".partial-") as scratch:
        raw = Path(scratch) / "download"
        _download(download.url, raw, progress=progress, timeout=timeout)
        if download.archive_sha256 is not None:
            _verify(raw, download.archive_sha256, download.url)
        unpacked = Path(scratch) / "file"
        if download.archive is None:
            raw.replace(unpacked)
        elif download.archive == "gz":
            _gunzip(raw, unpacked, download.url)
        else:
            _untar_member(raw, download.member, unpacked, download.url)
        if download.sha256 is not None:
            _verify(unpacked, download.sha256, f"{download.url} ({download.member or 'file'})")
        os.replace(unpacked, destination)
    return destination


def _download(url: str, path: Path, *, progress: bool, timeout: float) -> None:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response, open(path, "wb") as out:
            total = int(response.headers.get("Content-Length") or 0) or None
            if progress:
                from rich.progress import DownloadColumn, Progress, TransferSpeedColumn

                with Progress(*Progress.get_default_columns(), DownloadColumn(), TransferSpeedColumn()) as bar:
                    task = bar.add_task(f"downloading {PurePosixPath(url).name}", total=total)
                    while block := response.read(CHUNK):
                        out.write(block)
                        bar.advance(task, len(block))
            else:
                shutil.copyfileobj(response, out, CHUNK)
            if total is not None and out.tell() != total:
                raise DatasetError(f"{url}: download ended after {out.tell()} of {total} bytes")
    except DatasetError:
        raise
    except (urllib.error.URLError, http.client.HTTPException, OSError, ValueError) as exc:
        reason = getattr(exc, "reason", None) or exc
        raise DatasetError(f"{url}: download failed ({reason})") from None


def _verify(path: Path, expected: str, what: str) -> None:
    actual = sha256_of(path)
    if actual != expected.lower():
        raise DatasetError(f"{what}: sha256 mismatch (expected {expected}, got {actual}); nothing was cached")


def _gunzip(archive: Path, out: Path, url: str) -> None:
    try:
        with gzip.open(archive, "rb") as src, open(out, "wb") as dst:
            shutil.copyfileobj(src, dst, CHUNK)
    except (OSError, EOFError) as exc:
        raise DatasetError(f"{url}: not a valid gzip file ({exc})") from None


def _untar_member(archive: Path, member: str, out: Path, url: str) -> None:
    """Copy one regular-file member out; an archive with any escaping member is refused whole."""
    try:
        with tarfile.open(archive, "r:*") as tar:
            members = tar.getmembers()
            for info in members:
                name = PurePosixPath(info.name)
                if name.is_absolute() or ".." in name.parts:
                    raise DatasetError(f"{url}: archive member {info.name!r} points outside the archive; refusing it")
            wanted = [info for info in members if info.name == member or str(PurePosixPath(info.name)) == member]
            if not wanted:
                raise DatasetError(f"{url}: archive has no member {member!r}")
            if not wanted[-1].isfile():
                raise DatasetError(f"{url}: archive member {member!r} is not a regular file")
            with tar.extractfile(wanted[-1]) as src, open(out, "wb") as dst:
                shutil.copyfileobj(src, dst, CHUNK)
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise DatasetError(f"{url}: not a valid tar archive ({exc})") from None
