"""The content-addressed file store."""

from __future__ import annotations

import hashlib
import io
import shutil
from pathlib import Path

import pytest

from ipalm.graph.errors import PayloadTooLarge
from ipalm.graph.files import FileStore, is_sha256


def test_put_addresses_by_sha256_and_dedupes(tmp_path: Path) -> None:
    store = FileStore(tmp_path)
    first = store.put(b"hello")
    again = store.put(io.BytesIO(b"hello"))
    assert first.sha256 == hashlib.sha256(b"hello").hexdigest() == again.sha256
    assert (first.created, again.created) == (True, False)
    assert store.read(first.sha256) == b"hello"
    assert list(store) == [first.sha256]
    assert store.path_for(first.sha256).relative_to(tmp_path).parts[:2] == (
        first.sha256[:2],
        first.sha256[2:4],
    )


def test_put_many_stores_each_content_once(tmp_path: Path) -> None:
    store = FileStore(tmp_path)
    existing = store.put(b"old")
    blobs = store.put_many([b"a", b"b", b"a", b"old"])
    assert [b.created for b in blobs] == [True, True, False, False]
    assert blobs[3].sha256 == existing.sha256
    assert sorted(store) == sorted({b.sha256 for b in blobs})
    assert store.read(blobs[1].sha256) == b"b"


def test_put_many_remakes_a_directory_removed_under_it(tmp_path: Path) -> None:
    store = FileStore(tmp_path)
    first, second = store.put_many([b"a", b"b"])
    # The store has seen the directories exist; someone removes one behind its back.
    shutil.rmtree(tmp_path / first.sha256[:2])
    assert not store.exists(first.sha256)
    again = store.put_many([b"a", b"b"])
    assert [b.created for b in again] == [True, False]
    assert store.read(first.sha256) == b"a"
    assert store.read(second.sha256) == b"b"


def test_no_temporary_files_are_left_behind(tmp_path: Path) -> None:
    store = FileStore(tmp_path, max_bytes=4)
    store.put_many([b"1", b"22"])
    with pytest.raises(PayloadTooLarge):
        store.put(b"12345")
    with pytest.raises(PayloadTooLarge):
        store.put_many([b"1", b"12345"])
    assert [p.name for p in tmp_path.rglob("*") if p.is_file() and p.name.startswith(".")] == []
    assert len(list(store)) == 2


@pytest.mark.parametrize(
    "name",
    ["../../etc/passwd", "..\\..\\x", "C:\\Users\\x", "", "ab" * 40, "A" * 64, "0" * 63 + "/"],
)
def test_only_hex_digests_are_paths(tmp_path: Path, name: str) -> None:
    store = FileStore(tmp_path)
    assert not is_sha256(name)
    with pytest.raises(ValueError):
        store.path_for(name)
    assert not store.exists(name)


def test_a_missing_blob_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        FileStore(tmp_path).read("0" * 64)
