"""``ipalm serve --workers N``: N uvicorn processes, each accepting on a socket of its own.

uvicorn's own multi-worker mode hands one listening socket to every worker, and asyncio accepts
every pending connection at once: a burst of new keep-alive connections (32 clients starting
together) all go to whichever worker woke first, and the others idle. Here the parent binds N
sockets to the same address with ``SO_REUSEPORT``, so Linux spreads new connections over them
by a hash of each connection's addresses, and every worker serves one of them. A socket only
joins that spread when its worker's server listens on it, after the app has started, so no
connection waits for a worker that is still importing.

The parent only supervises. It keeps its copy of every socket open, so a worker that dies
leaves its socket listening: connections routed to it wait in its queue until the replacement,
started at once (at most once a second per socket), accepts them. SIGTERM or SIGINT stops it:
it closes its copies of the sockets, sends SIGTERM to every worker (uvicorn's graceful
shutdown: in-flight requests finish, idle connections close), waits up to ``STOP_TIMEOUT``
seconds, kills whatever is left and exits 0. Workers also ask Linux to send them SIGTERM if the
parent dies without stopping them (``PR_SET_PDEATHSIG``), so even a SIGKILLed parent leaves no
orphans.

Without ``SO_REUSEPORT`` (not Linux) ``serve_workers`` falls back to uvicorn's own mode.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import socket
import sys
import time
from multiprocessing.connection import wait
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any

import uvicorn
from uvicorn.config import STARTUP_FAILURE

#: The app factory every ``ipalm serve`` process runs (``uvicorn --factory``).
APP = "ipalm.schema.app:app_from_environment"
#: Seconds the parent waits for its workers' graceful shutdown before it kills them.
STOP_TIMEOUT = 10.0
#: A socket's worker is started again at most once in this many seconds.
RESTART_INTERVAL = 1.0
_PR_SET_PDEATHSIG = 1

log = logging.getLogger("uvicorn.error")
_spawn = multiprocessing.get_context("spawn")


def reuseport_available() -> bool:
    """Whether the kernel balances connections over ``SO_REUSEPORT`` sockets (Linux)."""
    return sys.platform.startswith("linux") and hasattr(socket, "SO_REUSEPORT")


def serve_options(host: str, port: int, log_level: str, workers: int = 1) -> dict[str, Any]:
    """uvicorn's options for ``ipalm serve`` with ``APP``: the app factory, no Server header."""
    return {
        "factory": True,
        "host": host,
        "port": port,
        "workers": workers,
        "log_level": log_level,
        "server_header": False,
    }


def server_config(host: str, port: int, log_level: str) -> uvicorn.Config:
    """The uvicorn configuration of one ``ipalm serve`` worker."""
    return uvicorn.Config(APP, **serve_options(host, port, log_level))


def bind_reuseport(host: str, port: int, count: int) -> list[socket.socket]:
    """``count`` TCP sockets bound to ``host:port``, each with ``SO_REUSEADDR`` and
    ``SO_REUSEPORT`` (port 0: one free port for all), not listening yet: a worker's server
    listens once its app has started, so Linux never routes a connection to a worker still
    importing. OSError (EADDRINUSE) when anything else listens there already:
    ``SO_REUSEPORT`` alone would quietly share the port with another server of the user."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    if port:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host, port))
    sockets: list[socket.socket] = []
    try:
        for _ in range(count):
            sock = socket.socket(family, socket.SOCK_STREAM)
            sockets.append(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind((host, port))
            port = sock.getsockname()[1]
    except OSError:
        for sock in sockets:
            sock.close()
        raise
    return sockets


def _die_with_parent(parent: int) -> None:
    """Ask Linux for a SIGTERM when the parent process dies; exit at once if it already has."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the parent's stop() is the only guard
        return
    if os.getppid() != parent:
        sys.exit(0)


def _worker(config: uvicorn.Config, sock: socket.socket, parent: int) -> None:
    """The body of a worker process: one uvicorn server on ``sock`` until SIGTERM/SIGINT."""
    _die_with_parent(parent)
    config.configure_logging()
    # SIGINT (a terminal's Ctrl-C reaches the workers too) ends the server without a traceback.
    with contextlib.suppress(KeyboardInterrupt):
        uvicorn.Server(config).run(sockets=[sock])


class Supervisor:
    """One worker process per socket, restarted when it dies, stopped on SIGTERM/SIGINT."""

    def __init__(
        self,
        config: uvicorn.Config,
        sockets: list[socket.socket],
        stop_timeout: float = STOP_TIMEOUT,
    ) -> None:
        self.config = config
        self.sockets = sockets
        self.stop_timeout = stop_timeout
        self.workers: list[BaseProcess | None] = [None] * len(sockets)
        self._started = [0.0] * len(sockets)
        self._signals: list[int] = []

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._signals.append(signum)

    def _start(self, slot: int) -> None:
        process = _spawn.Process(
            target=_worker,
            args=(self.config, self.sockets[slot], os.getpid()),
            name=f"ipalm-worker-{slot}",
        )
        process.start()
        self.workers[slot] = process
        self._started[slot] = time.monotonic()

    def run(self) -> int:
        """Start the workers and supervise them until a signal; the exit code (0, or uvicorn's
        STARTUP_FAILURE when a worker could not start its app)."""
        previous = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGTERM, signal.SIGINT)
        }
        code = 0
        try:
            for slot in range(len(self.sockets)):
                self._start(slot)
            code = self._supervise()
        finally:
            self.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return code

    def _supervise(self) -> int:
        """Restart workers that exit until a signal arrives; the exit code."""
        while not self._signals:
            now = time.monotonic()
            alive = [p.sentinel for p in self.workers if p is not None and p.exitcode is None]
            pending = [
                self._started[slot] + RESTART_INTERVAL - now
                for slot, p in enumerate(self.workers)
                if p is None or p.exitcode is not None
            ]
            timeout = max(0.0, min([0.2, *pending]))
            if alive:
                wait(alive, timeout)
            else:
                time.sleep(timeout)
            for slot, process in enumerate(self.workers):
                if self._signals:
                    break
                if process is not None and process.exitcode is None:
                    continue
                if process is not None and process.exitcode == STARTUP_FAILURE:
                    log.error(
                        "worker %d [%s] could not start the app (exit code %d); stopping",
                        slot,
                        process.pid,
                        STARTUP_FAILURE,
                    )
                    return STARTUP_FAILURE
                if time.monotonic() < self._started[slot] + RESTART_INTERVAL:
                    continue
                if process is not None:
                    log.warning(
                        "worker %d [%s] exited unexpectedly (exit code %s); starting a new one",
                        slot,
                        process.pid,
                        process.exitcode,
                    )
                    process.close()
                self._start(slot)
        log.info("received %s; stopping the workers", signal.Signals(self._signals[0]).name)
        return 0

    def stop(self) -> None:
        """Close the parent's sockets, SIGTERM every worker, wait up to ``stop_timeout``
        seconds (a second signal: not at all), then kill the rest. Idempotent."""
        for sock in self.sockets:
            sock.close()  # the workers' copies are the last: they close them as they stop
        running = [p for p in self.workers if p is not None and p.exitcode is None]
        for process in running:
            process.terminate()  # SIGTERM
        seen = len(self._signals)
        deadline = time.monotonic() + self.stop_timeout
        for process in running:
            while process.exitcode is None and len(self._signals) <= seen:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                process.join(min(left, 0.2))
        for process in running:
            if process.exitcode is None:
                log.warning("worker [%s] did not stop in time; killing it", process.pid)
                process.kill()
                process.join()


def serve_workers(host: str, port: int, workers: int, log_level: str) -> int:
    """Serve the app on ``host:port`` with ``workers`` processes, one ``SO_REUSEPORT`` socket
    each, until SIGTERM/SIGINT; the exit code. Falls back (with a warning) to uvicorn's own
    multi-worker mode, one shared socket, where ``SO_REUSEPORT`` is not available."""
    config = server_config(host, port, log_level)  # also configures the parent's logging
    if not reuseport_available():
        log.warning(
            "SO_REUSEPORT is not available here: uvicorn's workers share one socket, and"
            " connections may not spread over them"
        )
        uvicorn.run(APP, **serve_options(host, port, log_level, workers))
        return 0
    try:
        sockets = bind_reuseport(host, port, workers)
    except OSError as exc:
        log.error("cannot listen on %s:%d: %s", host, port, exc)
        return STARTUP_FAILURE
    log.info(
        "ipalm serve on http://%s:%d: %d worker processes, one SO_REUSEPORT socket each"
        " (parent [%d])",
        host,
        sockets[0].getsockname()[1],
        workers,
        os.getpid(),
    )
    return Supervisor(config, sockets).run()
