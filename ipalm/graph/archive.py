"""The ``ipalm dump`` archive: a tar of entity chunks (JSON Lines), files by hash, a manifest.

Members, in this order (see docs/store.md, "Archives"):

- ``format.json``: the format's name and version, first, so that a reader refuses an archive
  it cannot read before anything else;
- ``entities/NNNNNN-<kind>.jsonl``: one chunk of entities of one kind (``portable.KINDS`` order),
  one canonical JSON object a line; each ``files/<sha256>`` a chunk refers to comes before it;
- ``manifest.json``, last: format version, ipalm version, the filters, counts per kind, and the
  SHA-256 of every other member, in member order.

Written as a stream (a pipe works), deterministically: fixed order, mtime 0, uid/gid 0, no
user names; a ``.gz`` or ``.tgz`` name is gzip-compressed with a zero gzip timestamp.
Reading checks everything first (``ArchiveReader.verify``) and only then yields the chunks.
"""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import os
import re
import tarfile
import zlib
from collections import Counter
from collections.abc import Callable, Container, Iterable, Iterator
from contextlib import ExitStack, closing
from functools import partial
from pathlib import Path
from typing import IO, Any, BinaryIO, cast

import orjson

from ipalm import __version__
from ipalm.graph.files import FileStore
from ipalm.graph.loading import MeasurementChecks, load_chunks, parallel_possible
from ipalm.graph.normalize import canonical_json
from ipalm.graph.paging import MAX_PAGE_SIZE
from ipalm.graph.portable import (
    KINDS,
    BlobBuffer,
    Chunk,
    DumpFilter,
    EncodedChunk,
    Loader,
    LoadError,
    LoadReport,
    ProgressCallback,
    iter_chunks,
)
from ipalm.graph.store import GraphStore
from ipalm.graph.timestamps import format_time

FORMAT = "ipalm-archive"
#: The version this ipalm writes and the newest it reads.
FORMAT_VERSION = 1
FORMAT_MEMBER = "format.json"
MANIFEST_MEMBER = "manifest.json"
#: Largest entity chunk member read (a page of measurements with long inline series).
MAX_CHUNK_BYTES = 1 << 30
MAX_MANIFEST_BYTES = 256 << 20

#: Entity lines: compact JSON with sorted keys, the same bytes for the same entity.
_SORTED = orjson.OPT_SORT_KEYS
_CHUNK_NAME = re.compile(r"^entities/(\d{6})-([a-z_]+)\.jsonl$")
_FILE_NAME = re.compile(r"^files/([0-9a-f]{64})$")


class ArchiveError(LoadError):
    """An archive is refused; the message names the member at fault."""


_READ_ERRORS = (tarfile.TarError, EOFError, OSError, gzip.BadGzipFile, zlib.error)


class _Checked(io.RawIOBase):
    """A member's stream whose read errors (a truncated or corrupt archive) are an
    ArchiveError naming the member."""

    def __init__(self, handle: IO[bytes], name: str) -> None:
        super().__init__()
        self._handle = handle
        self._name = name

    def readable(self) -> bool:
        """A member is read, never written."""
        return True

    def read(self, size: int | None = -1) -> bytes:
        """Up to ``size`` bytes (all that is left by default)."""
        try:
            return self._handle.read(-1 if size is None else size)
        except _READ_ERRORS as exc:
            raise ArchiveError(f"member {self._name!r}: truncated or corrupt ({exc})") from None

    def readinto(self, buffer: Any) -> int:
        """Read into a buffer (what ``shutil.copyfileobj`` and ``io`` wrappers call)."""
        data = self.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)


def _info(name: str, size: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.size = size
    info.mtime = 0
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    return info


#: The header block ``tarfile`` writes for a member with an empty name and size 0 (mtime 0,
#: mode 0644, no owner): every member's header is this with its name, size and checksum.
_TEMPLATE = _info("", 0).tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape")
_BLOCK = tarfile.BLOCKSIZE
_RECORD = tarfile.RECORDSIZE
_MAX_USTAR_SIZE = 8**11  # 8 GiB: the largest size the header's 12 octal digits hold


def tar_header(name: str, size: int) -> bytes:
    """The header block ``tarfile`` (PAX format) writes for a member of ``_info(name, size)``,
    made from a template: an ASCII name under 100 bytes and a size under 8 GiB need no PAX
    extended header, so only the name, the size and the checksum differ. Other members are
    given to ``tarfile`` itself."""
    raw = name.encode("ascii", "replace")
    if len(raw) >= 100 or not name.isascii() or size >= _MAX_USTAR_SIZE:
        return _info(name, size).tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape")
    block = bytearray(_TEMPLATE)
    block[0 : len(raw)] = raw
    block[124:136] = b"%011o\0" % size
    block[148:156] = b"        "
    block[148:155] = b"%06o\0" % sum(block)
    return bytes(block)


class TarStream:
    """A tar written straight to a stream, byte for byte what ``tarfile.open(fileobj=out,
    mode="w|", format=PAX_FORMAT)`` writes for ``_info`` members, without its per-member
    header objects (the archive's members are many and small)."""

    def __init__(self, out: BinaryIO) -> None:
        self.out = out
        self.offset = 0

    def _pad(self, size: int) -> None:
        if size % _BLOCK:
            self.out.write(b"\0" * (_BLOCK - size % _BLOCK))
        self.offset += -(-size // _BLOCK) * _BLOCK

    def add(self, name: str, data: bytes) -> None:
        """A member holding ``data``."""
        header = tar_header(name, len(data))
        self.out.write(header)
        self.offset += len(header)
        self.out.write(data)
        self._pad(len(data))

    def add_file(self, name: str, path: Path) -> None:
        """A member holding a file's bytes, copied in blocks of 1 MiB."""
        with path.open("rb") as blob:
            size = os.fstat(blob.fileno()).st_size
            header = tar_header(name, size)
            self.out.write(header)
            self.offset += len(header)
            left = size
            while left > 0:
                block = blob.read(min(left, 1 << 20))
                if not block:
                    raise OSError(f"{path}: shorter than its {size} bytes while it was read")
                self.out.write(block)
                left -= len(block)
        self._pad(size)

    def close(self) -> None:
        """The end of the archive: two zero blocks, then zeros to a whole record."""
        end = self.offset + 2 * _BLOCK
        self.out.write(b"\0" * (2 * _BLOCK + (-end) % _RECORD))


def _is_gzip(path: Path) -> bool:
    return path.suffix in (".gz", ".tgz")


def write_archive(
    out: BinaryIO,
    chunks: Iterable[Chunk],
    files: FileStore,
    where: DumpFilter | None = None,
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Write the chunks and the files they refer to as an archive to ``out`` (a stream);
    the manifest written. Memory: one chunk at a time, plus the hashes of the files written."""
    where = where or DumpFilter()
    members: dict[str, str] = {}
    counts: Counter[str] = Counter()
    written: set[str] = set()
    tar = TarStream(out)

    def add(name: str, data: bytes) -> None:
        tar.add(name, data)
        members[name] = hashlib.sha256(data).hexdigest()

    add(
        FORMAT_MEMBER,
        canonical_json({"format": FORMAT, "format_version": FORMAT_VERSION}).encode(),
    )
    for index, chunk in enumerate(chunks):
        for record in chunk.files:
            if record.sha256 in written:
                continue
            name = f"files/{record.sha256}"
            tar.add_file(name, files.path_for(record.sha256))
            members[name] = record.sha256
            written.add(record.sha256)
        body = b"".join(orjson.dumps(line, option=_SORTED) + b"\n" for line in chunk.lines)
        add(f"entities/{index:06d}-{chunk.kind}.jsonl", body)
        counts[chunk.kind] += len(chunk.lines)
        if progress is not None:
            progress(chunk.kind, len(chunk.lines))
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "ipalm_version": __version__,
        "filters": {
            "datasets": list(where.datasets),
            "since": format_time(where.since) if where.since else None,
        },
        "counts": {kind: counts.get(kind, 0) for kind in KINDS} | {"files": len(written)},
        "members": members,
    }
    add(MANIFEST_MEMBER, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())
    tar.close()
    return manifest


def dump_to_path(
    path: Path,
    chunks: Iterable[Chunk],
    files: FileStore,
    where: DumpFilter | None = None,
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Write an archive to a file (gzip for a ``.gz``/``.tgz`` name); the manifest.

    The archive is written beside its name and renamed into place once complete, so that a
    dump that fails leaves no half archive under that name.
    """
    partial = path.with_name(path.name + ".partial")
    try:
        with ExitStack() as stack:
            raw = stack.enter_context(partial.open("wb"))
            out: BinaryIO | gzip.GzipFile = raw
            if _is_gzip(path):
                out = stack.enter_context(
                    gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0)
                )
            manifest = write_archive(cast(BinaryIO, out), chunks, files, where, progress)
        with partial.open("rb") as written:  # durable before it takes the name
            os.fsync(written.fileno())
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    partial.replace(path)
    return manifest


def dump_store(
    store: GraphStore,
    path: Path,
    where: DumpFilter | None = None,
    progress: ProgressCallback | None = None,
    page: int = MAX_PAGE_SIZE,
) -> dict[str, Any]:
    """``ipalm dump``: write what ``where`` keeps of ``store`` (all by default) with its
    files as an archive at ``path``, ``page`` entities a chunk; the manifest written."""
    return dump_to_path(path, iter_chunks(store, where, page), store.files, where, progress)


def _check_name(name: str) -> None:
    if name.startswith("/") or "\\" in name or any(p in ("..", "") for p in name.split("/")):
        raise ArchiveError(f"member {name!r}: a path that leaves the archive's folder")
    if name in (FORMAT_MEMBER, MANIFEST_MEMBER):
        return
    if not (_CHUNK_NAME.match(name) or _FILE_NAME.match(name)):
        raise ArchiveError(f"member {name!r}: not a member of an ipalm archive")


class ArchiveReader:
    """Reads an archive file in two streaming passes: ``verify`` checks every member, the
    manifest and (through ``check``) every entity, writing nothing; ``chunks`` then yields
    the entity chunks, storing each file member in a file store on the way."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.manifest: dict[str, Any] | None = None

    def _members(self) -> Iterator[tuple[tarfile.TarInfo, IO[bytes]]]:
        last: str | None = None
        try:
            with tarfile.open(self.path, mode="r|*") as tar:
                for info in tar:
                    last = info.name
                    _check_name(info.name)
                    if not info.isreg():
                        raise ArchiveError(f"member {info.name!r}: not a regular file")
                    handle = tar.extractfile(info)
                    assert handle is not None
                    yield info, cast(IO[bytes], _Checked(handle, info.name))
        except _READ_ERRORS as exc:
            after = f" after member {last!r}" if last else ""
            raise ArchiveError(
                f"{self.path}: truncated{after} or not an ipalm archive ({exc})"
            ) from None

    @staticmethod
    def _read(info: tarfile.TarInfo, handle: IO[bytes], cap: int) -> bytes:
        if info.size > cap:
            raise ArchiveError(f"member {info.name!r}: {info.size} bytes, more than {cap}")
        data = handle.read()
        if len(data) != info.size:
            raise ArchiveError(f"member {info.name!r}: truncated")
        return data

    @staticmethod
    def _hash_stream(info: tarfile.TarInfo, handle: IO[bytes], sink: Any = None) -> str:
        h = hashlib.sha256()
        size = 0
        while block := handle.read(1 << 20):
            h.update(block)
            size += len(block)
            if sink is not None:
                sink.write(block)
        if size != info.size:
            raise ArchiveError(f"member {info.name!r}: truncated")
        return h.hexdigest()

    @staticmethod
    def _format(data: bytes, name: str) -> dict[str, Any]:
        try:
            value = json.loads(data)
        except ValueError:
            raise ArchiveError(f"member {name!r}: not JSON") from None
        if not isinstance(value, dict) or value.get("format") != FORMAT:
            raise ArchiveError(f"member {name!r}: not the format of an ipalm archive")
        version = value.get("format_version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise ArchiveError(f"member {name!r}: no format_version")
        if version > FORMAT_VERSION:
            raise ArchiveError(
                f"member {name!r}: archive format version {version} is newer than this ipalm"
                f" ({__version__}) reads (up to {FORMAT_VERSION}): load it with a newer ipalm"
            )
        if version < 1:
            raise ArchiveError(f"member {name!r}: unknown archive format version {version}")
        return value

    @staticmethod
    def _encoded(name: str, data: bytes) -> EncodedChunk:
        match = _CHUNK_NAME.match(name)
        assert match is not None
        return EncodedChunk(match.group(2), data)

    def verify(
        self,
        check: Callable[[Chunk | EncodedChunk, str], None],
        max_file_bytes: int,
        encoded: Container[str] = (),
    ) -> dict[str, Any]:
        """Check the whole archive without writing anything; its manifest.

        Every member's SHA-256 against the manifest (and a file's against its name), no
        member missing from it or left out of it, and ``check(chunk, member name)`` on every
        entity chunk, in order (chunks of the kinds in ``encoded`` not parsed). ArchiveError
        (or ``check``'s LoadError) names the member.
        """
        seen: dict[str, str] = {}
        counts: Counter[str] = Counter()
        manifest: dict[str, Any] | None = None
        for info, handle in self._members():
            name = info.name
            if manifest is not None:
                raise ArchiveError(f"member {name!r}: after {MANIFEST_MEMBER}")
            if name in seen:
                raise ArchiveError(f"member {name!r}: twice in the archive")
            if not seen and name != FORMAT_MEMBER:
                raise ArchiveError(
                    f"member {name!r}: the archive does not start with {FORMAT_MEMBER}"
                )
            if name == FORMAT_MEMBER:
                data = self._read(info, handle, 1 << 16)
                self._format(data, name)
                seen[name] = hashlib.sha256(data).hexdigest()
            elif name == MANIFEST_MEMBER:
                manifest = self._format(self._read(info, handle, MAX_MANIFEST_BYTES), name)
            elif name.startswith("files/"):
                if info.size > max_file_bytes:
                    raise ArchiveError(
                        f"member {name!r}: {info.size} bytes, more than the file store's limit"
                        f" of {max_file_bytes}"
                    )
                digest = self._hash_stream(info, handle)
                if digest != name.removeprefix("files/"):
                    raise ArchiveError(f"member {name!r}: its content's SHA-256 is {digest}")
                seen[name] = digest
            else:
                data = self._read(info, handle, MAX_CHUNK_BYTES)
                seen[name] = hashlib.sha256(data).hexdigest()
                raw = self._encoded(name, data)
                counts[raw.kind] += raw.count
                check(raw if raw.kind in encoded else raw.decode(name), name)
        if manifest is None:
            last = next(reversed(seen), None) if seen else None
            raise ArchiveError(
                f"{self.path}: truncated: no {MANIFEST_MEMBER} (last member read: {last!r})"
            )
        listed = manifest.get("members")
        if not isinstance(listed, dict):
            raise ArchiveError(f"member {MANIFEST_MEMBER!r}: no members")
        for name, digest in seen.items():
            if name not in listed:
                raise ArchiveError(f"member {name!r}: not in the manifest")
            if listed[name] != digest:
                raise ArchiveError(
                    f"member {name!r}: SHA-256 {digest}, the manifest says {listed[name]}"
                )
        for name in listed:
            if name not in seen:
                raise ArchiveError(f"member {name!r}: in the manifest but not in the archive")
        stated = manifest.get("counts") or {}
        for kind, n in counts.items():
            if stated.get(kind) != n:
                raise ArchiveError(
                    f"member {MANIFEST_MEMBER!r}: counts {kind} {stated.get(kind)}, the archive"
                    f" holds {n}"
                )
        self.manifest = manifest
        return manifest

    def chunks(
        self, files: FileStore, encoded: Container[str] = ()
    ) -> Iterator[tuple[str, Chunk | EncodedChunk]]:
        """The entity chunks with their member names, after ``verify``; each file member is
        stored in ``files`` (unless there) before the chunks after it. A member that changed
        since ``verify`` is refused. Chunks of the kinds in ``encoded`` are not parsed."""
        assert self.manifest is not None, "verify first"
        listed: dict[str, str] = self.manifest["members"]
        blobs = BlobBuffer(files)
        for info, handle in self._members():
            name = info.name
            if name in (FORMAT_MEMBER, MANIFEST_MEMBER):
                continue
            if name.startswith("files/"):
                sha = name.removeprefix("files/")
                if info.size > blobs.budget:  # streamed, not held in memory
                    if not files.exists(sha) and files.put(cast(BinaryIO, handle)).sha256 != sha:
                        raise ArchiveError(f"member {name!r}: changed since it was checked")
                    continue
                try:
                    blobs.add(sha, partial(self._read, info, handle, files.max_bytes))
                except LoadError:
                    raise ArchiveError(f"member {name!r}: changed since it was checked") from None
                continue
            blobs.flush()
            data = self._read(info, handle, MAX_CHUNK_BYTES)
            if hashlib.sha256(data).hexdigest() != listed.get(name):
                raise ArchiveError(f"member {name!r}: changed since it was checked")
            raw = self._encoded(name, data)
            yield name, raw if raw.kind in encoded else raw.decode(name)


def load_archive(
    store: GraphStore,
    path: Path,
    map_user: dict[str, str] | None = None,
    progress: ProgressCallback | None = None,
    jobs: int = 1,
) -> LoadReport:
    """Load an archive into ``store``: check all of it first (nothing is written if any
    member, checksum or entity is wrong), then write it chunk by chunk (see ``Loader``), the
    measurements by ``jobs`` worker processes (``loading.load_chunks``)."""
    loader = Loader(store, map_user)
    reader = ArchiveReader(path)
    if parallel_possible(loader, jobs):
        with closing(MeasurementChecks(loader, jobs)) as checks:
            reader.verify(checks, store.files.max_bytes, {"measurements"})
            checks.finish_all()
    else:
        reader.verify(loader.check, store.files.max_bytes)
    return load_chunks(loader, reader.chunks(store.files, {"measurements"}), progress, jobs)
