"""``ipalm serve --workers 2`` on SQLite, as real processes: connections dealt evenly to both
workers, uploads through both all land exactly once, SIGTERM stops everything and frees the
port, a SIGKILLed worker is replaced; and the SQLite store's cross-process write lock.

The workers are found as the children of the server process (``/proc/<pid>/task/*/children``)
and their connections by mapping the socket inodes of ``/proc/<pid>/fd`` to the ESTABLISHED rows
of ``/proc/net/tcp`` whose local port is the server's.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from ipalm.client import is_retryable
from ipalm.graph import open_store
from ipalm.graph.store import GraphStore
from ipalm.schema import auth
from ipalm.server.launch import stored_upload_ids
from tests.samples import legacy_shaped_document, sample_files
from tests.server_process import ROOT, ServerProcess

pytestmark = [
    pytest.mark.slow,  # multi-process servers
    pytest.mark.skipif(
        not sys.platform.startswith("linux"),
        reason="handing connections to workers, and /proc, are Linux's",
    ),
]

UPLOAD = (
    "mutation U($document: JSONObject!, $files: [FileInput!]) {"
    " uploadMeasurement(document: $document, files: $files) { accepted created uploadId } }"
)
CONNECTIONS = 16


@dataclass
class Served:
    """A running ``ipalm serve --workers 2`` over a SQLite store with one user's token."""

    server: ServerProcess
    store: GraphStore
    token: str

    @property
    def pid(self) -> int:
        assert self.server.process is not None
        return self.server.process.pid

    def client(self) -> httpx.Client:
        """A client of its own connection (timeouts long enough for a starting worker)."""
        return httpx.Client(
            base_url=self.server.base,
            headers={"Authorization": f"Bearer {self.token}"},
            timeout=60,
        )


def start_server(tmp: Path) -> Served:
    """A store with user alice and one measurement (no seeding on start), and 2 workers on it."""
    store = open_store(f"sqlite:///{tmp}/ipalm.db", str(tmp / "files"))
    store.setup()
    store.create_user("alice", "alice@example.org", "CTU")
    token = auth.new_token()
    store.create_token("alice", auth.token_hash(token), "workers")
    doc = legacy_shaped_document(0, seed=99)
    store.write_measurement(doc, "alice", sample_files(doc))
    server = ServerProcess(store.url, store.files.root, tmp / "serve.log", workers=2)
    try:
        server.start()
    except BaseException:
        store.close()
        raise
    return Served(server, store, token)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """One server for the tests that leave it running."""
    running = start_server(tmp_path_factory.mktemp("workers"))
    yield running
    running.server.stop()
    running.store.close()


# -- /proc ---------------------------------------------------------------------------------


def worker_pids(parent: int) -> list[int]:
    """The worker processes of the server process ``parent`` (multiprocessing's spawned
    children, not its resource tracker)."""
    found = []
    for children in Path(f"/proc/{parent}/task").glob("*/children"):
        for pid in children.read_text().split():
            try:
                command = Path(f"/proc/{pid}/cmdline").read_bytes()
            except FileNotFoundError:
                continue
            if b"spawn_main" in command:
                found.append(int(pid))
    return sorted(found)


#: The states of /proc/net/tcp's ``st`` column that the tests look for.
ESTABLISHED, LISTEN = "01", "0A"


def tcp_sockets(tables: list[Path]) -> Iterator[tuple[int, str, str]]:
    """(local port, state, inode) of every socket in Linux's /proc TCP ``tables`` (``tcp``,
    ``tcp6``)."""
    for table in tables:
        for line in table.read_text().splitlines()[1:]:
            fields = line.split()
            # fields[1] is "ADDRESS:PORT" in hex, fields[3] the state, fields[9] the inode
            yield int(fields[1].rsplit(":", 1)[1], 16), fields[3], fields[9]


def established(pid: int, port: int) -> int:
    """How many ESTABLISHED TCP connections to local ``port`` process ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    tables = [Path(f"/proc/{pid}/net/tcp"), Path(f"/proc/{pid}/net/tcp6")]
    return sum(
        1
        for local, state, inode in tcp_sockets(tables)
        if state == ESTABLISHED and local == port and inode in inodes
    )


def listening_sockets(port: int) -> int | None:
    """How many sockets listen on TCP ``port`` (any address), from Linux's /proc/net/tcp and
    tcp6; None where those tables do not exist."""
    tables = [t for t in (Path("/proc/net/tcp"), Path("/proc/net/tcp6")) if t.exists()]
    if not tables:
        return None
    return sum(1 for local, state, _ in tcp_sockets(tables) if state == LISTEN and local == port)


def connections_per_worker(served: Served) -> dict[int, int]:
    """Each worker's established connections to the server's port."""
    return {pid: established(pid, served.server.port) for pid in worker_pids(served.pid)}


def wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    """Poll ``condition`` every 50 ms; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def open_connections(served: Served, stack: ExitStack, count: int) -> None:
    """``count`` keep-alive connections opened at once (as load clients starting together),
    each answered once and left open."""
    clients = [stack.enter_context(served.client()) for _ in range(count)]
    barrier = threading.Barrier(count)
    statuses: list[int] = []

    def first_request(client: httpx.Client) -> None:
        barrier.wait(timeout=30)
        statuses.append(client.get("/healthz").status_code)

    threads = [threading.Thread(target=first_request, args=(c,)) for c in clients]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=90)
    assert statuses == [200] * count


def assert_spread(served: Served, count: int) -> None:
    """The two workers hold the ``count`` open connections, dealt in turn: half each."""
    per_worker: dict[int, int] = {}

    def all_seen() -> bool:
        nonlocal per_worker
        per_worker = connections_per_worker(served)
        return sum(per_worker.values()) == count

    wait_for(all_seen, 10, f"{count} established connections, have {per_worker}")
    assert len(per_worker) == 2, per_worker
    assert max(per_worker.values()) - min(per_worker.values()) <= 1, per_worker


# -- uploads -------------------------------------------------------------------------------


def upload(client: httpx.Client, doc: dict[str, Any]) -> dict[str, Any]:
    """``uploadMeasurement`` of one document (multipart with its files), retried on
    retryable answers; its UploadResult."""
    files = sample_files(doc)
    variables = {"document": doc, "files": [{"name": n, "file": None} for n in files]}
    operations = json.dumps({"query": UPLOAD, "variables": variables})
    mapping = {str(i): [f"variables.files.{i}.file"] for i in range(len(files))}
    parts = {str(i): (n, d, "application/octet-stream") for i, (n, d) in enumerate(files.items())}
    for attempt in range(10):
        if files:
            response = client.post(
                "/graphql",
                data={"operations": operations, "map": json.dumps(mapping)},
                files=parts,
                headers={"GraphQL-Require-Preflight": "1"},
            )
        else:
            response = client.post(
                "/graphql", content=operations, headers={"Content-Type": "application/json"}
            )
        body = response.json()
        codes = {e.get("extensions", {}).get("code") for e in body.get("errors") or []}
        if response.status_code == 200 and not codes:
            result: dict[str, Any] = body["data"]["uploadMeasurement"]
            return result
        assert is_retryable(response.status_code, codes), body
        time.sleep(0.05 * 2**attempt)
    raise AssertionError(f"upload {doc['upload_id']} still retryable after 10 attempts")


# -- the tests -----------------------------------------------------------------------------


def test_keep_alive_connections_spread_over_both_workers(served: Served) -> None:
    assert len(worker_pids(served.pid)) == 2
    assert listening_sockets(served.server.port) == 1  # the parent's, dealing connections
    with ExitStack() as stack:
        open_connections(served, stack, CONNECTIONS)
        assert_spread(served, CONNECTIONS)


def test_uploads_through_both_workers_all_land_once(served: Served) -> None:
    each = 2
    docs = [
        [legacy_shaped_document(c * each + i, object_count=4, seed=7) for i in range(each)]
        for c in range(CONNECTIONS)
    ]
    results: list[list[dict[str, Any]]] = [[] for _ in range(CONNECTIONS)]
    errors: list[BaseException] = []
    barrier = threading.Barrier(CONNECTIONS)
    with ExitStack() as stack:
        clients = [stack.enter_context(served.client()) for _ in range(CONNECTIONS)]

        def run(number: int) -> None:
            try:
                client = clients[number]
                client.get("/healthz")
                barrier.wait()
                for doc in docs[number]:
                    results[number].append(upload(client, doc))
                # The next client's documents again, most likely through the other worker.
                for doc in docs[(number + 1) % CONNECTIONS]:
                    results[number].append(upload(client, doc))
            except BaseException as exc:
                errors.append(exc)
                barrier.abort()

        threads = [threading.Thread(target=run, args=(n,)) for n in range(CONNECTIONS)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=120)
        assert not errors, errors
        assert not any(t.is_alive() for t in threads)
        assert_spread(served, CONNECTIONS)  # the uploads came through both workers
        stored = stored_upload_ids(served.server.base, served.token, "alice")
    sent = {doc["upload_id"] for batch in docs for doc in batch}
    acknowledged = {r["uploadId"] for batch in results for r in batch if r["accepted"]}
    assert acknowledged == sent
    created = [r["uploadId"] for batch in results for r in batch if r["created"]]
    assert sorted(created) == sorted(sent)  # each created once, its repeat found it
    assert len(stored) == len(set(stored))
    assert set(stored) == sent | {"sample-99-0"}


def test_a_killed_worker_is_replaced_and_the_server_keeps_answering(served: Served) -> None:
    before = worker_pids(served.pid)
    assert len(before) == 2
    os.kill(before[1], signal.SIGKILL)
    with ExitStack() as stack:
        # The surviving worker takes every connection until the replacement has started.
        open_connections(served, stack, 4)
    wait_for(
        lambda: len(now := worker_pids(served.pid)) == 2 and before[1] not in now,
        30,
        "a replacement worker",
    )
    replacement = (set(worker_pids(served.pid)) - set(before)).pop()

    def replacement_serves() -> bool:
        with ExitStack() as stack:
            open_connections(served, stack, 2)
            return connections_per_worker(served).get(replacement, 0) > 0

    wait_for(replacement_serves, 60, "the replacement to take connections")
    with ExitStack() as stack:
        open_connections(served, stack, CONNECTIONS)
        assert_spread(served, CONNECTIONS)
        assert connections_per_worker(served)[replacement] > 0
    log = served.server.log.read_text()
    assert re.search(rf"worker \d+ \[{before[1]}\] exited unexpectedly", log), log[-2000:]


def test_sigterm_stops_every_worker_and_frees_the_port(tmp_path: Path) -> None:
    served = start_server(tmp_path)
    try:
        workers = worker_pids(served.pid)
        assert len(workers) == 2
        with ExitStack() as stack:
            open_connections(served, stack, 4)  # idle keep-alive connections do not hold it up
            started = time.monotonic()
            assert served.server.process is not None
            served.server.process.send_signal(signal.SIGTERM)
            assert served.server.process.wait(timeout=10) == 0
        assert time.monotonic() - started < 5
        for pid in workers:
            assert not Path(f"/proc/{pid}").exists(), f"worker {pid} outlived the server"
        with socket.socket() as s:  # nothing listens on the port any more
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("127.0.0.1", served.server.port))
        with pytest.raises(httpx.ConnectError):
            httpx.get(f"{served.server.base}/healthz", timeout=2)
    finally:
        served.server.stop()
        served.store.close()


# -- the SQLite store's cross-process write lock -------------------------------------------

WRITER = """
import sys
from ipalm.graph import open_store
from tests.samples import legacy_shaped_document, sample_files

url, files, seed, count = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
store = open_store(url, files)
print("ready", flush=True)
sys.stdin.readline()
for i in range(count):
    doc = legacy_shaped_document(i, object_count=4, seed=seed)
    store.write_measurement(doc, "alice", sample_files(doc))
store.close()
print("done", flush=True)
"""


def writer(url: str, files: Path, seed: int, count: int) -> subprocess.Popen[str]:
    """A process that opens the store, says ready, and writes ``count`` measurements on its
    next line of input."""
    return subprocess.Popen(
        [sys.executable, "-c", WRITER, url, str(files), str(seed), str(count)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def test_writers_in_two_processes_take_turns_and_lose_nothing(tmp_path: Path) -> None:
    import fcntl  # (the module is skipped where there is none)

    url = f"sqlite:///{tmp_path}/ipalm.db"
    store = open_store(url, str(tmp_path / "files"))
    try:
        store.setup()
        store.create_user("alice", "alice@example.org", "CTU")
        sidecar = tmp_path / "ipalm.db-writelock"
        assert sidecar.exists()  # the writes above took the flock
        count = 25
        processes = [writer(url, store.files.root, seed, count) for seed in (1, 2)]
        try:
            for process in processes:
                assert process.stdout is not None
                assert process.stdout.readline().strip() == "ready"
            # While another process holds the flock, the writers wait for it.
            with sidecar.open("rb") as held:
                fcntl.flock(held, fcntl.LOCK_EX)
                for process in processes:
                    assert process.stdin is not None
                    process.stdin.write("go\n")
                    process.stdin.flush()
                time.sleep(0.5)
                assert store.counts()["measurements"] == 0
                fcntl.flock(held, fcntl.LOCK_UN)
            for process in processes:
                out, _ = process.communicate(timeout=60)
                assert process.returncode == 0
                assert out.strip() == "done"
        finally:
            for process in processes:
                if process.poll() is None:
                    process.kill()
                    process.wait()
        counts = store.counts()
        assert counts["measurements"] == 2 * count
        assert counts["objectInstances"] == 4
        report = store.rebuild_priors(apply=False)
        assert report.measurements == 2 * count
        assert report.mismatches == (), report
    finally:
        store.close()


def test_a_writer_without_the_flock_still_serialises_through_sqlite(tmp_path: Path) -> None:
    import sqlite3

    url = f"sqlite:///{tmp_path}/ipalm.db"
    store = open_store(url, str(tmp_path / "files"))
    try:
        store.setup()
        raw = sqlite3.connect(tmp_path / "ipalm.db", isolation_level=None)
        # SQLite's write lock taken as the sqlite3 shell or an older ipalm would: no flock.
        raw.execute("BEGIN IMMEDIATE")
        done = threading.Event()

        def write() -> None:
            store.create_user("alice", "alice@example.org", "CTU")
            done.set()

        thread = threading.Thread(target=write)
        thread.start()
        assert not done.wait(0.5)  # waits in SQLite's busy handler, not on the flock
        raw.execute("COMMIT")
        raw.close()
        thread.join(timeout=30)
        assert done.is_set()
        assert store.counts()["users"] == 1
    finally:
        store.close()
