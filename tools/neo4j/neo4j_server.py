#!/usr/bin/env python3
"""Fetch, start, stop and query an embedded Neo4j Community server for tests.

The server is ``Launcher.java`` (next to this file) run by the JDK's single-file
source launcher against the Neo4j Community jars, which ``fetch`` copies from Maven
Central into a cache outside the repository. Standard library only.

Command line::

    neo4j_server.py fetch
    neo4j_server.py start [--data-dir DIR] [--port N]   # prints bolt://127.0.0.1:PORT
    neo4j_server.py status [--data-dir DIR]             # prints the URI, exit 0 if up
    neo4j_server.py stop [--data-dir DIR]

The same operations are importable: :func:`fetch`, :func:`start`, :func:`stop` and
:func:`status`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import os
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

TOOL_DIR = Path(__file__).resolve().parent
REPO_ROOT = TOOL_DIR.parent.parent
POM = TOOL_DIR / "pom.xml"
LAUNCHER = TOOL_DIR / "Launcher.java"

HOST = "127.0.0.1"
READY_TIMEOUT = 120.0
STOP_TIMEOUT = 60.0

#: Name of the file, inside a finished ``lib`` directory, that marks it complete.
COMPLETE_MARKER = ".ipalm-complete"
#: File that marks a directory as a data dir of ours (so it may be wiped).
DATA_DIR_MARKER = ".ipalm-neo4j-data-dir"
SERVER_JSON = "server.json"
LOG_NAME = "neo4j.log"
HOME_NAME = "home"
TMP_NAME = "tmp"

#: JVM options. Heap capped at 1 GiB; the serial GC and C1-only JIT start faster
#: and keep RSS lower than the G1/C2 defaults for a short-lived test server. C1-only
#: reserves 48 MiB for compiled code by default, which Cypher's generated classes fill
#: in a few minutes of varied load: the JVM then stops compiling and every new query
#: runs interpreted (bench/load.py then ran at half its throughput). 240 MiB is C2's default. The
#: ``--add-opens`` flags are the ones Neo4j's own start script passes; without them
#: the page cache and transaction log fall back to slower code paths and log
#: warnings. ``IPALM_NEO4J_JAVA_OPTS`` is appended (so it wins, e.g. ``-Xmx2g``).
JAVA_OPTS: tuple[str, ...] = (
    "-Xmx1g",
    "-XX:+UseSerialGC",
    "-XX:TieredStopAtLevel=1",
    "-XX:ReservedCodeCacheSize=240m",
    "--add-opens=java.base/java.nio=ALL-UNNAMED",
    "--add-opens=java.base/java.io=ALL-UNNAMED",
    "--add-opens=java.base/sun.nio.ch=ALL-UNNAMED",
    "-Dlog4j2.disable.jmx=true",
    "-Dio.netty.tryReflectionSetAccessible=true",
)

#: Processes started by :func:`start` in this interpreter, so :func:`stop` can reap them.
_CHILDREN: dict[int, subprocess.Popen[bytes]] = {}


class Neo4jServerError(RuntimeError):
    """Raised when the jars cannot be fetched or the server cannot be started."""


@dataclasses.dataclass(frozen=True)
class ServerInfo:
    """A running server, as recorded in ``<data-dir>/server.json``."""

    pid: int
    port: int
    uri: str
    data_dir: str
    log: str
    version: str
    started_at: float

    def to_json(self) -> str:
        """Serialise to the ``server.json`` format."""
        return json.dumps(dataclasses.asdict(self), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str) -> ServerInfo:
        """Parse the ``server.json`` format."""
        raw: dict[str, Any] = json.loads(text)
        return cls(
            pid=int(raw["pid"]),
            port=int(raw["port"]),
            uri=str(raw["uri"]),
            data_dir=str(raw["data_dir"]),
            log=str(raw["log"]),
            version=str(raw.get("version", "")),
            started_at=float(raw.get("started_at", 0.0)),
        )


def _log(message: str) -> None:
    print(f"neo4j_server: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- fetch


def neo4j_version(pom: Path = POM) -> str:
    """Return the ``neo4j.version`` property of ``pom``."""
    ns = {"m": "http://maven.apache.org/POM/4.0.0"}
    node = ET.parse(pom).getroot().find("m:properties/m:neo4j.version", ns)
    if node is None or not (node.text or "").strip():
        raise Neo4jServerError(f"{pom} has no <neo4j.version> property")
    return (node.text or "").strip()


def cache_root() -> Path:
    """Return the jar cache root: ``$IPALM_NEO4J_CACHE`` or ``~/.cache/ipalm/neo4j``."""
    env = os.environ.get("IPALM_NEO4J_CACHE")
    root = Path(env) if env else Path.home() / ".cache" / "ipalm" / "neo4j"
    root = root.expanduser().resolve()
    if root == REPO_ROOT or REPO_ROOT in root.parents:
        # The jars are GPL-3.0 Neo4j Community: never let them land in the repository.
        raise Neo4jServerError(f"jar cache {root} must be outside the repository {REPO_ROOT}")
    return root


def lib_dir(version: str | None = None) -> Path:
    """Return the cache ``lib`` directory for ``version`` (default: the pom's)."""
    return cache_root() / (version or neo4j_version()) / "lib"


def _is_complete(lib: Path) -> bool:
    return (lib / COMPLETE_MARKER).is_file()


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (serialises concurrent fetches)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def fetch() -> Path:
    """Ensure the Neo4j jars are in the cache and return the ``lib`` directory.

    Maven copies the jars into a temporary sibling directory, the completion marker
    is written there, and the directory is then renamed to ``lib`` in one step, so an
    interrupted fetch never leaves a ``lib`` that looks usable. A complete cache is
    left alone.
    """
    version = neo4j_version()
    lib = lib_dir(version)
    if _is_complete(lib):
        return lib
    mvn = shutil.which("mvn")
    if mvn is None:
        raise Neo4jServerError("Maven ('mvn') is needed to fetch the Neo4j jars; not on PATH")
    version_dir = lib.parent
    with _locked(version_dir / ".lock"):
        if _is_complete(lib):  # Someone else finished while we waited for the lock.
            return lib
        # We hold the lock, so anything left over is from an interrupted fetch.
        for stale in version_dir.glob(".lib-tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)
        if lib.exists():
            shutil.rmtree(lib)
        tmp = Path(tempfile.mkdtemp(prefix=".lib-tmp-", dir=version_dir))
        try:
            tmp.chmod(0o755)  # mkdtemp makes it 0700; the cache may be shared.
            _log(f"fetching Neo4j {version} jars with Maven into {lib} ...")
            started = time.monotonic()
            cmd = [
                mvn, "-q", "-B", "-f", str(POM), "dependency:copy-dependencies",
                f"-DoutputDirectory={tmp}", "-DincludeScope=runtime",
            ]  # fmt: skip
            result = subprocess.run(
                cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, check=False
            )
            jars = sorted(tmp.glob("*.jar"))
            if result.returncode != 0 or not any(j.name.startswith("neo4j-") for j in jars):
                output = (result.stdout + result.stderr).strip()
                raise Neo4jServerError(
                    f"'{shlex.join(cmd)}' failed (exit {result.returncode}):\n{output}"
                )
            marker = {"version": version, "jars": len(jars), "fetched_at": time.time()}
            (tmp / COMPLETE_MARKER).write_text(json.dumps(marker) + "\n")
            os.rename(tmp, lib)
            _log(f"fetched {len(jars)} jars in {time.monotonic() - started:.1f} s")
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return lib


# --------------------------------------------------------------------- processes


def default_data_dir() -> Path:
    """Return the default data dir, ``${TMPDIR:-/tmp}/ipalm-neo4j``."""
    return Path(os.environ.get("TMPDIR") or "/tmp") / "ipalm-neo4j"


def _resolve_data_dir(data_dir: str | os.PathLike[str] | None) -> Path:
    return Path(data_dir).expanduser().resolve() if data_dir else default_data_dir().resolve()


def free_port() -> int:
    """Return a TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((HOST, 0))
        return int(sock.getsockname()[1])


def bolt_ping(port: int, host: str = HOST, timeout: float = 2.0) -> bool:
    """Return whether a Bolt server on ``host:port`` completes a version handshake."""
    # Magic preamble, then four version proposals: 5.8 down to 5.0, 4.4, none, none.
    handshake = bytes.fromhex("6060B017") + struct.pack(">4I", 0x00080805, 0x00000404, 0, 0)
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            sock.sendall(handshake)
            reply = b""
            while len(reply) < 4:
                chunk = sock.recv(4 - len(reply))
                if not chunk:
                    return False
                reply += chunk
    except OSError:
        return False
    return reply != b"\x00\x00\x00\x00"


def _pid_alive(pid: int) -> bool:
    """Return whether ``pid`` is a live (non-zombie) process running our launcher."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    proc = Path("/proc") / str(pid)
    if not Path("/proc/self").exists():
        return True  # No procfs: trust kill(0).
    try:
        stat = (proc / "stat").read_text()
        cmdline = (proc / "cmdline").read_bytes()
    except OSError:
        return False
    state = stat.rpartition(")")[2].split()[0]
    # A zombie is dead; a pid reused by an unrelated process is not ours.
    return state not in ("Z", "X") and LAUNCHER.name.encode() in cmdline


def _wait_dead(pid: int, timeout: float) -> bool:
    """Wait until ``pid`` has exited; return whether it did within ``timeout``."""
    child = _CHILDREN.get(pid)
    deadline = time.monotonic() + timeout
    while True:
        if child is not None and child.poll() is not None:
            return True
        if child is None and not _pid_alive(pid):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)


def _terminate(pid: int, timeout: float) -> None:
    """SIGTERM ``pid``; SIGKILL it if it is still alive after ``timeout`` seconds."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    if not _wait_dead(pid, timeout):
        _log(f"pid {pid} ignored SIGTERM for {timeout:.0f} s; sending SIGKILL")
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        _wait_dead(pid, 10.0)
    child = _CHILDREN.pop(pid, None)
    if child is not None:
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.wait(timeout=1.0)


def _read_info(data_dir: Path) -> ServerInfo | None:
    try:
        return ServerInfo.from_json((data_dir / SERVER_JSON).read_text())
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _tail(path: Path, lines: int = 40) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return f"(no log at {path})"
    return "\n".join(text.splitlines()[-lines:])


def _java() -> str:
    java_home = os.environ.get("JAVA_HOME")
    if java_home and (Path(java_home) / "bin" / "java").is_file():
        return str(Path(java_home) / "bin" / "java")
    java = shutil.which("java")
    if java is None:
        raise Neo4jServerError("Java 17+ ('java') is needed to run Neo4j; not on PATH")
    return java


def _prepare_data_dir(data_dir: Path, keep: bool = False) -> None:
    """Create ``data_dir`` or wipe the database files of a previous run in it (unless
    ``keep``: then the database of the previous run is opened again)."""
    if data_dir.exists() and any(data_dir.iterdir()) and not (data_dir / DATA_DIR_MARKER).exists():
        raise Neo4jServerError(
            f"{data_dir} is not empty and was not made by this tool; refusing to wipe it"
        )
    data_dir.mkdir(parents=True, exist_ok=True)
    (data_dir / DATA_DIR_MARKER).touch()
    for name in (HOME_NAME, TMP_NAME) if not keep else ():
        shutil.rmtree(data_dir / name, ignore_errors=True)
    for name in (LOG_NAME, SERVER_JSON):
        (data_dir / name).unlink(missing_ok=True)


def _port_bindable(port: int) -> bool:
    """Return whether a server could listen on ``HOST:port`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((HOST, port))
        except OSError:
            return False
    return True


def _launch(lib: Path, data_dir: Path, port: int, timeout: float) -> int:
    """Start the launcher on ``port`` and wait for it to be ready; return its pid."""
    if not _port_bindable(port):
        # Fail fast: Neo4j only binds Bolt after ~8 s of starting its databases.
        raise Neo4jServerError(f"{HOST}:{port}: Address already in use")
    log_path = data_dir / LOG_NAME
    scratch = data_dir / TMP_NAME
    scratch.mkdir(exist_ok=True)
    cmd = [
        _java(),
        *JAVA_OPTS,
        # Keep JNA's and Netty's native-library scratch files out of ~/.cache and /tmp.
        f"-Djava.io.tmpdir={scratch}",
        f"-Djna.tmpdir={scratch}",
        *shlex.split(os.environ.get("IPALM_NEO4J_JAVA_OPTS", "")),
        "-cp",
        f"{lib}{os.sep}*",
        str(LAUNCHER),
        str(data_dir / HOME_NAME),
        str(port),
        "--ignore-stdin",  # Detached: stdin is /dev/null; stop via SIGTERM.
    ]
    with log_path.open("ab") as log:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=data_dir,
            start_new_session=True,  # Survives the caller's terminal and Ctrl-C.
        )
    _CHILDREN[proc.pid] = proc
    ready_line = f"READY bolt://{HOST}:{port}"
    deadline = time.monotonic() + timeout
    try:
        while True:
            code = proc.poll()
            if code is not None:
                _CHILDREN.pop(proc.pid, None)
                raise Neo4jServerError(
                    f"Neo4j exited with code {code} before it was ready; "
                    f"last lines of {log_path}:\n{_tail(log_path)}"
                )
            try:
                ready = ready_line in log_path.read_text(errors="replace")
            except OSError:
                ready = False
            if ready and bolt_ping(port):
                return proc.pid
            if time.monotonic() >= deadline:
                raise Neo4jServerError(
                    f"Neo4j was not ready within {timeout:.0f} s; "
                    f"last lines of {log_path}:\n{_tail(log_path)}"
                )
            time.sleep(0.1)
    except BaseException:
        # Timeout, Ctrl-C, ...: do not leave an unrecorded server behind.
        if proc.poll() is None:
            _terminate(proc.pid, 10.0)
        raise


# ------------------------------------------------------------------ public API


def status(data_dir: str | os.PathLike[str] | None = None) -> ServerInfo | None:
    """Return the server recorded in ``data_dir`` if it is alive and answering Bolt."""
    info = _read_info(_resolve_data_dir(data_dir))
    if info is None or not _pid_alive(info.pid) or not bolt_ping(info.port):
        return None
    return info


def stop(data_dir: str | os.PathLike[str] | None = None, timeout: float = STOP_TIMEOUT) -> bool:
    """Stop the server recorded in ``data_dir``; return whether one was running.

    Sends SIGTERM (the launcher then shuts Neo4j down cleanly), waits up to
    ``timeout`` seconds, then SIGKILLs. Removes ``server.json``. Doing nothing is
    not an error.
    """
    path = _resolve_data_dir(data_dir)
    info = _read_info(path)
    was_running = False
    if info is not None and _pid_alive(info.pid):
        was_running = True
        _terminate(info.pid, timeout)
    (path / SERVER_JSON).unlink(missing_ok=True)
    return was_running


def start(
    data_dir: str | os.PathLike[str] | None = None,
    port: int | None = None,
    timeout: float = READY_TIMEOUT,
    keep: bool = False,
) -> ServerInfo:
    """Start an empty server in ``data_dir`` and return it once it answers Bolt.

    Fetches the jars if needed. A server already recorded in ``data_dir`` is stopped
    first, and the database files of earlier runs are wiped, so every start is empty;
    with ``keep``, they are kept and the server opens the previous run's database (to
    restart a server after a stop, on the same ``port``, as after an outage).
    With no ``port``, a free one is picked (and re-picked if it is taken in the
    meantime). The process is detached (own session) and outlives the caller; stop
    it with :func:`stop`.
    """
    path = _resolve_data_dir(data_dir)
    lib = fetch()
    if stop(path):
        _log(f"stopped the server previously running in {path}")
    _prepare_data_dir(path, keep)
    attempts = 1 if port is not None else 3
    for attempt in range(1, attempts + 1):
        chosen = port if port is not None else free_port()
        try:
            pid = _launch(lib, path, chosen, timeout)
        except Neo4jServerError as exc:
            raced = "Address already in use" in str(exc) or "BindException" in str(exc)
            if port is None and raced and attempt < attempts:
                _log(f"port {chosen} was taken meanwhile; retrying with another")
                if not keep:
                    shutil.rmtree(path / HOME_NAME, ignore_errors=True)
                continue
            raise
        info = ServerInfo(
            pid=pid,
            port=chosen,
            uri=f"bolt://{HOST}:{chosen}",
            data_dir=str(path),
            log=str(path / LOG_NAME),
            version=neo4j_version(),
            started_at=time.time(),
        )
        tmp = path / f".{SERVER_JSON}.tmp"
        tmp.write_text(info.to_json())
        os.replace(tmp, path / SERVER_JSON)
        return info
    raise AssertionError("unreachable")


# ------------------------------------------------------------------------- CLI


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line interface; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("fetch", help="download the Neo4j jars into the cache")
    data_dir_help = f"data directory (default: {default_data_dir()})"
    start_cmd = commands.add_parser("start", help="start a fresh server; print its bolt URI")
    start_cmd.add_argument("--data-dir", help=data_dir_help)
    start_cmd.add_argument("--port", type=int, help="Bolt port (default: a free one)")
    start_cmd.add_argument(
        "--timeout", type=float, default=READY_TIMEOUT, help="seconds to wait for READY"
    )
    start_cmd.add_argument(
        "--keep",
        action="store_true",
        help="keep the database of the previous run in the data dir (default: wipe it)",
    )
    for name, text in (("stop", "stop the server"), ("status", "print the URI if running")):
        commands.add_parser(name, help=text).add_argument("--data-dir", help=data_dir_help)
    args = parser.parse_args(argv)

    try:
        if args.command == "fetch":
            print(fetch())
        elif args.command == "start":
            print(start(args.data_dir, args.port, args.timeout, args.keep).uri, flush=True)
        elif args.command == "stop":
            stop(args.data_dir)
        else:
            info = status(args.data_dir)
            if info is None:
                return 1
            print(info.uri)
    except Neo4jServerError as exc:
        _log(str(exc))
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
