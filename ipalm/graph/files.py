"""The content-addressed file store: raw sensor files, images and recordings.

Files are addressed by the SHA-256 of their bytes and kept at ``<root>/<aa>/<bb>/<sha256>``.
Writes are atomic (a temporary file in the same directory, fsync, rename), equal contents are
stored once, and a size limit applies. No name from a document ever becomes a path: the only
path component that comes from outside is a hex digest, checked before use.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import re
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from ipalm.graph.errors import PayloadTooLarge

DEFAULT_MAX_FILE_BYTES = 256 * 1024 * 1024
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_CHUNK = 1024 * 1024


def is_sha256(text: str) -> bool:
    """Whether ``text`` is a lowercase hex SHA-256 digest (and so safe as a file name)."""
    return bool(_SHA256.match(text))


@dataclass(frozen=True, slots=True)
class StoredBlob:
    """The outcome of one ``put``: the content address, the size, and whether it was new."""

    sha256: str
    size: int
    created: bool


class FileStore:
    """Content-addressed blobs under one root directory."""

    def __init__(
        self, root: str | os.PathLike[str], max_bytes: int = DEFAULT_MAX_FILE_BYTES
    ) -> None:
        self.root = Path(root)
        self.max_bytes = max_bytes
        self._known_dirs: set[str] = set()

    def path_for(self, sha256: str) -> Path:
        """Where the blob ``sha256`` lives. Raises ValueError for anything but a hex digest."""
        if not is_sha256(sha256):
            raise ValueError(f"not a SHA-256 digest: {sha256[:80]!r}")
        return self.root / sha256[:2] / sha256[2:4] / sha256

    def exists(self, sha256: str) -> bool:
        """Whether the blob is stored."""
        # os.path rather than path_for's Path: a load asks this of every file it meets.
        return is_sha256(sha256) and os.path.isfile(
            os.path.join(self.root, sha256[:2], sha256[2:4], sha256)
        )

    def put(self, data: bytes | BinaryIO) -> StoredBlob:
        """Store bytes (or a binary stream) and return their address.

        Raises PayloadTooLarge, before anything is kept, when the content exceeds the limit.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=".incoming-", dir=self.root)
        tmp = Path(tmp_name)
        try:
            digest = hashlib.sha256()
            size = 0
            with os.fdopen(fd, "wb") as out:
                for chunk in _chunks(data):
                    size += len(chunk)
                    if size > self.max_bytes:
                        raise PayloadTooLarge(
                            f"file is larger than the limit of {self.max_bytes} bytes"
                        )
                    digest.update(chunk)
                    out.write(chunk)
                out.flush()
                os.fsync(out.fileno())
            sha = digest.hexdigest()
            target = self.path_for(sha)
            if target.is_file():
                return StoredBlob(sha, size, created=False)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp, target)
            _fsync_dir(target.parent)
            return StoredBlob(sha, size, created=True)
        finally:
            tmp.unlink(missing_ok=True)

    def put_many(self, contents: Sequence[bytes]) -> list[StoredBlob]:
        """Store several contents with two file-system syncs in all instead of two per file.

        The temporary files are written, synced together (``syncfs``), renamed into place and
        the directory entries synced together, which keeps each blob atomic and durable at a
        fraction of the cost of one fsync per file. Where ``syncfs`` is missing, each file
        and directory is fsynced instead.
        """
        if len(contents) == 1:
            return [self.put(contents[0])]
        for data in contents:
            if len(data) > self.max_bytes:
                raise PayloadTooLarge(f"file is larger than the limit of {self.max_bytes} bytes")
        results: list[StoredBlob | None] = [None] * len(contents)
        # Plain strings rather than Paths: a load stores thousands of small files here.
        pending: dict[str, tuple[str, int]] = {}
        root = os.fspath(self.root)
        os.makedirs(root, exist_ok=True)
        try:
            for index, data in enumerate(contents):
                sha = hashlib.sha256(data).hexdigest()
                if sha in pending or self.exists(sha):
                    results[index] = StoredBlob(sha, len(data), created=False)
                    continue
                fd, tmp_name = tempfile.mkstemp(prefix=".incoming-", dir=root)
                with os.fdopen(fd, "wb") as out:
                    out.write(data)
                pending[sha] = (tmp_name, len(data))
                results[index] = StoredBlob(sha, len(data), created=True)
            if pending:
                _sync_all(self.root, [Path(tmp) for tmp, _ in pending.values()])
                parents: set[str] = set()
                for sha, (tmp, _) in pending.items():
                    parent = os.path.join(root, sha[:2], sha[2:4])
                    self._rename_into(tmp, parent, sha)
                    parents.add(parent)
                grandparents = {os.path.dirname(p) for p in parents}
                _sync_all(self.root, [Path(p) for p in sorted(parents | grandparents)])
        finally:
            for tmp, _ in pending.values():
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp)
        return [r for r in results if r is not None]

    def _rename_into(self, tmp: str, parent: str, sha256: str) -> None:
        """Move a written temporary file to ``parent/sha256``, making ``parent`` first unless
        this store has already seen it exist."""
        if parent not in self._known_dirs:
            os.makedirs(parent, exist_ok=True)
            self._known_dirs.add(parent)
        try:
            os.replace(tmp, os.path.join(parent, sha256))
        except FileNotFoundError:  # the directory was removed under this store since
            os.makedirs(parent, exist_ok=True)
            os.replace(tmp, os.path.join(parent, sha256))

    def open(self, sha256: str) -> BinaryIO:
        """Open a stored blob for reading. Raises FileNotFoundError if it is not stored."""
        return self.path_for(sha256).open("rb")

    def read(self, sha256: str) -> bytes:
        """The bytes of a stored blob."""
        return self.path_for(sha256).read_bytes()

    def __iter__(self) -> Iterator[str]:
        """The digests of every stored blob, sorted."""
        if not self.root.is_dir():
            return iter(())
        return iter(sorted(p.name for p in self.root.glob("??/??/*") if is_sha256(p.name)))


def _chunks(data: bytes | BinaryIO) -> Iterator[bytes]:
    if isinstance(data, bytes | bytearray | memoryview):
        view = memoryview(data)
        for start in range(0, len(view), _CHUNK):
            yield bytes(view[start : start + _CHUNK])
        return
    while chunk := data.read(_CHUNK):
        yield chunk


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _syncfs(root: Path) -> bool:
    """Flush the whole file system holding ``root`` (Linux ``syncfs``); False if unavailable."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        syncfs = libc.syncfs
    except (OSError, AttributeError):
        return False
    fd = os.open(root, os.O_RDONLY)
    try:
        return bool(syncfs(fd) == 0)
    finally:
        os.close(fd)


def _sync_all(root: Path, paths: Sequence[Path]) -> None:
    if _syncfs(root):
        return
    for path in paths:
        if path.is_dir():
            _fsync_dir(path)
        else:
            with path.open("rb+") as f:
                os.fsync(f.fileno())
