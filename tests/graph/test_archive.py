"""``ipalm dump`` / ``ipalm load``: archives of a store, loaded into either backend."""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import tarfile
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from ipalm.graph.archive import (
    FORMAT_MEMBER,
    MANIFEST_MEMBER,
    ArchiveError,
    TarStream,
    _info,
    dump_store,
    load_archive,
)
from ipalm.graph.model import MeasurementFilter
from ipalm.graph.portable import DumpFilter, LoadError, logical_digest
from ipalm.graph.registry import open_store
from ipalm.graph.store import GraphStore, UploadItem
from ipalm.schema import auth
from tests.portable_data import ALICE_TOKEN, populate
from tests.samples import legacy_shaped_document, sample_files
from tests.store_digest import store_digest


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GraphStore]:
    """A SQLite store with one of every kind of entity (``tests/portable_data``)."""
    root = tmp_path_factory.mktemp("source")
    store = open_store(f"sqlite:///{root}/ipalm.db", str(root / "files"))
    store.setup()
    populate(store)
    yield store
    store.close()


@pytest.fixture(scope="module")
def archive(source: GraphStore, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The source dumped with small pages, so that measurements span several chunks."""
    path = tmp_path_factory.mktemp("archive") / "store.tar"
    dump_store(source, path, page=10)
    return path


def members(path: Path) -> list[tuple[str, bytes]]:
    """An archive's members, in order, with their bytes."""
    with tarfile.open(path, "r:*") as tar:
        found = []
        for info in tar:
            handle = tar.extractfile(info)
            assert handle is not None
            found.append((info.name, handle.read()))
        return found


def write_members(path: Path, items: list[tuple[str, bytes]], fix_manifest: bool) -> None:
    """Write members as a tar; with ``fix_manifest``, the manifest's hashes and counts are
    recomputed, so that only the change made to a member is wrong."""
    if fix_manifest:
        manifest = json.loads(dict(items)[MANIFEST_MEMBER])
        manifest["members"] = {
            name: hashlib.sha256(data).hexdigest()
            for name, data in items
            if name != MANIFEST_MEMBER
        }
        counts = dict.fromkeys(manifest["counts"], 0)
        for name, data in items:
            if name.startswith("entities/"):
                kind = name.split("-", 1)[1].removesuffix(".jsonl")
                counts[kind] += len(data.splitlines())
        manifest["counts"] = counts | {"files": manifest["counts"]["files"]}
        items = [
            (n, json.dumps(manifest).encode() if n == MANIFEST_MEMBER else d) for n, d in items
        ]
    with tarfile.open(path, "w") as tar:
        for name, data in items:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))


def measurement_chunks(items: list[tuple[str, bytes]]) -> list[int]:
    return [i for i, (name, _) in enumerate(items) if name.endswith("-measurements.jsonl")]


def with_refused_measurement(
    archive: Path, out: Path
) -> tuple[list[tuple[str, bytes]], list[int], str]:
    """Write ``archive`` to ``out`` with line 4 of its third measurement chunk naming a
    property no store knows (the manifest fixed, so that only the store refuses it); the
    members written, the indices of the measurement chunks among them, and that chunk's
    name."""
    items = members(archive)
    chunks = measurement_chunks(items)
    name, data = items[chunks[2]]
    lines = data.splitlines()
    bad = json.loads(lines[3])
    bad["estimates"][0]["property"] = "no such property"
    lines[3] = json.dumps(bad).encode()
    items[chunks[2]] = (name, b"\n".join(lines) + b"\n")
    write_members(out, items, fix_manifest=True)
    return items, chunks, name


def test_a_load_brings_everything_and_a_second_load_writes_nothing(
    bare_store: GraphStore, source: GraphStore, archive: Path
) -> None:
    report = load_archive(bare_store, archive)
    assert report.written["measurements"] == source.counts()["measurements"]
    assert report.written["grasp_proposals"] == 5 and report.written["submissions"] == 1
    assert logical_digest(bare_store) == logical_digest(source)
    for kind in ("measurements", "sensorOutputs", "estimates", "files", "graspProposals"):
        assert bare_store.counts()[kind] == source.counts()[kind], kind
    before = store_digest(bare_store)
    again = load_archive(bare_store, archive)
    assert not any(again.written.values()), again.lines()
    assert again.present["measurements"] == report.written["measurements"]
    assert store_digest(bare_store) == before
    # the priors' statistics follow from the measurements and links loaded
    check = bare_store.rebuild_priors(apply=False)
    assert check.equal and check.max_difference < 1e-9


def test_the_same_store_dumps_the_same_bytes(source: GraphStore, tmp_path: Path) -> None:
    for name in ("a.tar", "b.tar", "a.tar.gz", "b.tar.gz"):
        dump_store(source, tmp_path / name)
    assert (tmp_path / "a.tar").read_bytes() == (tmp_path / "b.tar").read_bytes()
    assert (tmp_path / "a.tar.gz").read_bytes() == (tmp_path / "b.tar.gz").read_bytes()
    assert (
        gzip.decompress((tmp_path / "a.tar.gz").read_bytes()) == (tmp_path / "a.tar").read_bytes()
    )
    names = [name for name, _ in members(tmp_path / "a.tar")]
    assert names[0] == FORMAT_MEMBER and names[-1] == MANIFEST_MEMBER
    manifest = json.loads(dict(members(tmp_path / "a.tar"))[MANIFEST_MEMBER])
    assert set(manifest["members"]) == set(names[:-1])
    assert manifest["format_version"] == 1 and manifest["ipalm_version"]
    assert manifest["counts"]["measurements"] == source.counts()["measurements"]
    assert manifest["counts"]["files"] == source.counts()["files"]


def test_the_tar_writer_writes_what_tarfile_writes(tmp_path: Path) -> None:
    """``TarStream`` (headers from a template) against ``tarfile``'s own stream writer: the
    same bytes, for names and sizes of every shape, those that need a PAX header included."""
    blob = tmp_path / "blob"
    blob.write_bytes(bytes(range(256)) * 7)
    members_ = [
        ("format.json", b"{}"),
        ("files/" + "ab" * 32, None),
        ("entities/000001-measurements.jsonl", b"x" * 512),
        ("entities/000002-users.jsonl", b""),
        ("entities/" + "n" * 120 + ".jsonl", b"long name"),  # a PAX header
        ("entities/caf\u00e9.jsonl", b"not ascii"),  # a PAX header
        ("manifest.json", b"y" * 10_000),
    ]
    ours, theirs = io.BytesIO(), io.BytesIO()
    writer = TarStream(ours)
    with tarfile.open(fileobj=theirs, mode="w|", format=tarfile.PAX_FORMAT) as tar:
        for name, data in members_:
            if data is None:
                writer.add_file(name, blob)
                with blob.open("rb") as handle:
                    tar.addfile(_info(name, blob.stat().st_size), handle)
            else:
                writer.add(name, data)
                tar.addfile(_info(name, len(data)), io.BytesIO(data))
    writer.close()
    assert ours.getvalue() == theirs.getvalue()


def test_an_archive_holds_no_password_hash_token_or_email(
    source: GraphStore, archive: Path
) -> None:
    blob = b"".join(data for _, data in members(archive))
    for secret in (ALICE_TOKEN, auth.token_hash(ALICE_TOKEN), "alice@example.org", "password"):
        assert secret.encode() not in blob, secret
    users = [
        json.loads(line)
        for name, data in members(archive)
        if name.endswith("-users.jsonl")
        for line in data.splitlines()
    ]
    assert {u["username"] for u in users} == {"alice", "bob", "ipalm"}
    assert all(set(u) == {"username", "organization"} for u in users)


def test_missing_users_are_created_inactive_or_mapped(
    bare_store: GraphStore, source: GraphStore, archive: Path
) -> None:
    bare_store.create_user("carol", "carol@example.org", "CTU")
    load_archive(bare_store, archive, {"alice": "carol"})
    assert bare_store.get_user("alice") is None
    carol, bob = bare_store.get_user("carol"), bare_store.get_user("bob")
    assert carol is not None and carol.active
    assert bob is not None and not bob.active and bob.organization == "TUM"
    owners = {m.upload_id: m.owner for m in bare_store.list_measurements(first=500).items}
    assert owners["full-1"] == "carol" and owners["sample-0-1"] == "bob"
    assert owners["sample-0-0"] == "carol"
    with pytest.raises(LoadError, match="no user 'nobody'"):
        load_archive(bare_store, archive, {"alice": "nobody"})


def test_a_load_stopped_midway_keeps_whole_batches_and_resumes(
    bare_store: GraphStore, source: GraphStore, archive: Path
) -> None:
    seen: list[int] = []

    def crash(kind: str, count: int) -> None:
        if kind == "measurements":
            seen.append(count)
            if len(seen) == 3:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        load_archive(bare_store, archive, progress=crash, jobs=1)
    assert bare_store.counts()["measurements"] == sum(seen) < source.counts()["measurements"]
    report = load_archive(bare_store, archive)
    assert report.present["measurements"] == sum(seen)
    assert logical_digest(bare_store) == logical_digest(source)


def test_a_populated_store_keeps_its_own_and_gains_the_rest(
    bare_store: GraphStore, source: GraphStore, archive: Path
) -> None:
    bare_store.create_user("alice", "alice@example.org", "CTU")
    shared = [legacy_shaped_document(i, object_count=6) for i in (0, 2)]
    own = legacy_shaped_document(0, object_count=6, seed=7)
    bare_store.write_measurements([UploadItem(d, sample_files(d)) for d in [*shared, own]], "alice")
    report = load_archive(bare_store, archive)
    assert report.present["measurements"] == 2
    total = source.counts()["measurements"] + 1
    assert bare_store.counts()["measurements"] == total
    ids = {m.upload_id for m in bare_store.list_measurements(first=500).items}
    assert own["upload_id"] in ids and len(ids) == total
    check = bare_store.rebuild_priors(apply=False)
    assert check.equal and check.max_difference < 1e-9


def test_dataset_and_since_choose_what_is_dumped(source: GraphStore, tmp_path: Path) -> None:
    dump_store(source, tmp_path / "sample.tar", DumpFilter(("sample",)))
    manifest = json.loads(dict(members(tmp_path / "sample.tar"))[MANIFEST_MEMBER])
    wanted = source.list_measurements(MeasurementFilter(dataset="sample"), first=500)
    assert manifest["counts"]["measurements"] == len(wanted.items) == 24
    assert manifest["counts"]["objects"] == 6
    assert manifest["filters"]["datasets"] == ["sample"]
    assert manifest["counts"]["same_object_links"] == 1  # both its objects are sample ones
    later = DumpFilter(since=datetime.now(UTC) + timedelta(days=1))
    dump_store(source, tmp_path / "none.tar", later)
    manifest = json.loads(dict(members(tmp_path / "none.tar"))[MANIFEST_MEMBER])
    assert manifest["counts"]["measurements"] == 0 == manifest["counts"]["submissions"]
    assert manifest["counts"]["grasp_proposals"] == 0
    assert manifest["counts"]["categories"] == len(source.categories())


# -- bad archives: refused, naming the member, with nothing written ------------------------


def _truncated(items: list[tuple[str, bytes]], path: Path) -> str:
    write_members(path, items, fix_manifest=False)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return "member '[^']+': truncated"


@pytest.mark.parametrize("keep", [600, 2000, 0])
def test_an_archive_cut_anywhere_is_refused_as_truncated(
    keep: int, archive: Path, tmp_path: Path
) -> None:
    data = archive.read_bytes()
    # 0: within the manifest, the last member (its header is 512 bytes before its content)
    keep = keep or data.rindex(b"manifest.json") + 512 + 100
    (tmp_path / "cut.tar").write_bytes(data[:keep])
    target = open_store(f"sqlite:///{tmp_path}/t.db", str(tmp_path / "files"))
    try:
        target.setup()
        with pytest.raises(ArchiveError, match="truncated"):
            load_archive(target, tmp_path / "cut.tar")
        assert target.counts()["measurements"] == 0
    finally:
        target.close()


def _changed(items: list[tuple[str, bytes]], path: Path) -> str:
    index = measurement_chunks(items)[-1]
    name, data = items[index]
    items[index] = (name, data.replace(b'"mean":', b'"mean": ', 1))
    write_members(path, items, fix_manifest=False)
    return f"member '{name}': SHA-256 [0-9a-f]{{64}}, the manifest says"


def _changed_file(items: list[tuple[str, bytes]], path: Path) -> str:
    index = next(i for i, (n, _) in enumerate(items) if n.startswith("files/"))
    name, data = items[index]
    items[index] = (name, data + b"!")
    write_members(path, items, fix_manifest=True)
    return f"member '{name}': its content's SHA-256 is"


def _unlisted(items: list[tuple[str, bytes]], path: Path) -> str:
    extra = b"an extra blob"
    name = f"files/{hashlib.sha256(extra).hexdigest()}"
    items.insert(len(items) - 1, (name, extra))
    write_members(path, items, fix_manifest=False)
    return f"member '{name}': not in the manifest"


def _escaping(items: list[tuple[str, bytes]], path: Path) -> str:
    items.insert(1, ("files/../../etc/evil", b"x"))
    write_members(path, items, fix_manifest=True)
    return "member 'files/../../etc/evil': a path that leaves the archive's folder"


def _absolute(items: list[tuple[str, bytes]], path: Path) -> str:
    items.insert(1, ("/tmp/evil", b"x"))
    write_members(path, items, fix_manifest=True)
    return "member '/tmp/evil': a path that leaves"


def _newer(items: list[tuple[str, bytes]], path: Path) -> str:
    items[0] = (FORMAT_MEMBER, b'{"format":"ipalm-archive","format_version":2}')
    write_members(path, items, fix_manifest=True)
    return "member 'format.json': archive format version 2 is newer than this ipalm"


def _duplicated(items: list[tuple[str, bytes]], path: Path) -> str:
    index = measurement_chunks(items)[-1]
    name, data = items[index]
    first = data.splitlines(keepends=True)[0]
    items[index] = (name, data + first)
    write_members(path, items, fix_manifest=True)
    return f"{name} line \\d+: duplicated measurements entity"


def _duplicated_across_chunks(items: list[tuple[str, bytes]], path: Path) -> str:
    first, last = measurement_chunks(items)[0], measurement_chunks(items)[-1]
    line = items[first][1].splitlines(keepends=True)[0]
    name, data = items[last]
    items[last] = (name, data + line)
    write_members(path, items, fix_manifest=True)
    return f"{name} line \\d+: duplicated measurements entity"


BAD = {
    "truncated": _truncated,
    "changed member": _changed,
    "changed file": _changed_file,
    "member not in the manifest": _unlisted,
    "path leaving the folder": _escaping,
    "absolute path": _absolute,
    "newer format version": _newer,
    "duplicated entity": _duplicated,
    "duplicated across chunks": _duplicated_across_chunks,
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_archive_is_refused_naming_the_member_and_nothing_is_written(
    case: str, archive: Path, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    target = open_store(f"sqlite:///{tmp_path}/t.db", str(tmp_path / "files"))
    request.addfinalizer(target.close)
    target.setup()
    target.create_user("alice", "alice@example.org", "CTU")
    before = store_digest(target)
    bad = tmp_path / "bad.tar"
    make: Callable[[list[tuple[str, bytes]], Path], str] = BAD[case]
    message = make(members(archive), bad)
    with pytest.raises(LoadError, match=message):
        load_archive(target, bad)
    assert store_digest(target) == before
    assert not (tmp_path / "files").exists() or not any((tmp_path / "files").rglob("*"))


def test_a_bad_archive_writes_nothing_into_neo4j_either(
    archive: Path, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    from tests.conftest import make_store

    target = make_store("neo4j", tmp_path, request)
    before = store_digest(target)
    bad = tmp_path / "bad.tar"
    message = _duplicated(members(archive), bad)
    with pytest.raises(LoadError, match=message):
        load_archive(target, bad)
    assert store_digest(target) == before


def test_an_entity_of_an_unknown_user_is_refused(archive: Path, tmp_path: Path) -> None:
    items = members(archive)
    items = [(n, d) for n, d in items if not n.endswith("-users.jsonl")]
    write_members(tmp_path / "bad.tar", items, fix_manifest=True)
    target = open_store(f"sqlite:///{tmp_path}/t.db", str(tmp_path / "files"))
    try:
        target.setup()
        with pytest.raises(LoadError, match="user 'ipalm' is not among the archive's users"):
            load_archive(target, tmp_path / "bad.tar")
        assert target.counts()["measurements"] == 0
    finally:
        target.close()


def test_a_measurement_the_store_refuses_stops_the_load_at_its_batch(
    archive: Path, source: GraphStore, tmp_path: Path
) -> None:
    items, chunks, name = with_refused_measurement(archive, tmp_path / "bad.tar")
    target = open_store(f"sqlite:///{tmp_path}/t.db", str(tmp_path / "files"))
    try:
        target.setup()
        with pytest.raises(LoadError, match=f"{name} line 4 \\(upload '[^']+'\\): .*property"):
            load_archive(target, tmp_path / "bad.tar")
        # the batches before it are stored whole, nothing of its own batch
        before = sum(len(items[i][1].splitlines()) for i in chunks[:2])
        assert target.counts()["measurements"] == before
        load_archive(target, archive)  # the good archive completes the load
        assert logical_digest(target) == logical_digest(source)
    finally:
        target.close()


def test_a_dump_that_fails_leaves_no_archive(source: GraphStore, tmp_path: Path) -> None:
    def fail(kind: str, count: int) -> None:
        if kind == "measurements":
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        dump_store(source, tmp_path / "x.tar.gz", progress=fail)
    assert list(tmp_path.iterdir()) == []
