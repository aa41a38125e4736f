"""``ipalm serve --workers N``: N uvicorn processes; the parent accepts and deals connections.

uvicorn's own multi-worker mode hands one listening socket to every worker, and asyncio accepts
every pending connection at once: a burst of new keep-alive connections (32 clients starting
together) all go to whichever worker woke first, and the others idle. One ``SO_REUSEPORT``
socket per worker spreads them by a hash of their addresses, which is no better than chance:
32 load clients split between 18/14 and 21/11 in six runs, and the busier worker's clients
waited 70 % longer (a median of 136 against 80 ms).

So the parent listens on the one socket, accepts each connection and hands it, over a Unix
socket (``SCM_RIGHTS``), to the next worker in turn that is up; the worker serves it as if it
had accepted it. A connection stays with its worker, as keep-alive connections do anyway. The
parent only listens once every worker has started its app, so no connection waits for a worker
that is still importing; after that, a worker that dies gets no new connections until its
replacement (started at once, at most once a second per slot) has started.

SIGTERM or SIGINT stops it: it closes the listening socket, sends SIGTERM to every worker
(uvicorn's graceful shutdown: in-flight requests finish, idle connections close), waits up to
``STOP_TIMEOUT`` seconds, kills whatever is left and exits 0. Workers also ask Linux to send
them SIGTERM if the parent dies without stopping them (``PR_SET_PDEATHSIG``), and stop when
their Unix socket to it closes, so even a SIGKILLed parent leaves no orphans.

Where Unix sockets cannot pass descriptors (not Linux), ``serve_workers`` falls back to
uvicorn's own mode.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
from multiprocessing.connection import wait
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any

import uvicorn
from uvicorn.config import STARTUP_FAILURE

from ipalm.schema.settings import Settings

#: The app factory every ``ipalm serve`` process runs (``uvicorn --factory``).
APP = "ipalm.server.app:app_from_environment"
#: Seconds the parent waits for its workers' graceful shutdown before it kills them.
STOP_TIMEOUT = 10.0
#: A slot's worker is started again at most once in this many seconds.
RESTART_INTERVAL = 1.0
#: The listening socket's queue of connections not yet accepted.
BACKLOG = 2048
_PR_SET_PDEATHSIG = 1
#: What a worker sends the parent once its app has started.
_READY = b"R"

log = logging.getLogger("uvicorn.error")
_spawn = multiprocessing.get_context("spawn")


def handover_available() -> bool:
    """Whether the parent can hand accepted connections to its workers (Linux: Unix
    ``SOCK_SEQPACKET`` sockets that carry descriptors)."""
    return sys.platform.startswith("linux") and hasattr(socket, "send_fds")


def proxy_options(settings: Settings) -> dict[str, Any]:
    """uvicorn's options for forwarded headers: believed only from ``settings.trusted_proxies``
    (uvicorn's default would believe them from 127.0.0.1, so that any local process, or a
    proxy that does not set them, could pick the client address of the login limit)."""
    proxies = ",".join(settings.trusted_proxies)
    return {"proxy_headers": bool(proxies), "forwarded_allow_ips": proxies or ""}


def serve_options(host: str, port: int, log_level: str, workers: int = 1) -> dict[str, Any]:
    """uvicorn's options for ``ipalm serve`` with ``APP``: the app factory, no Server header,
    forwarded headers only from the trusted proxies ($IPALM_TRUSTED_PROXIES)."""
    return {
        "factory": True,
        "host": host,
        "port": port,
        "workers": workers,
        "log_level": log_level,
        "server_header": False,
        **proxy_options(Settings()),
    }


def server_config(host: str, port: int, log_level: str) -> uvicorn.Config:
    """The uvicorn configuration of one ``ipalm serve`` worker."""
    return uvicorn.Config(APP, **serve_options(host, port, log_level))


def bind_listener(host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``host:port`` (port 0: a free one) with ``SO_REUSEADDR``, not
    listening yet. OSError (EADDRINUSE) when something listens there already."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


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


class HandedServer(uvicorn.Server):
    """A uvicorn server without a listening socket: it serves the connections that the
    parent accepts and sends over ``channel`` (one descriptor per message), and says
    ``_READY`` on it once its app has started. It stops when the channel closes.

    uvicorn has no public call to serve an accepted connection, so this builds the protocol
    as uvicorn's start-up does (its ``http_protocol_class``, ``server_state`` and lifespan
    state: stable across the pinned versions, and tests/server/test_workers.py fails if not)."""

    def __init__(self, config: uvicorn.Config, channel: socket.socket) -> None:
        super().__init__(config)
        self.channel = channel

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        """Start the app (uvicorn's start-up with no sockets), then take connections."""
        await super().startup(sockets=[])
        loop = asyncio.get_running_loop()
        self.channel.setblocking(False)
        loop.add_reader(self.channel.fileno(), self._receive, loop)
        self.channel.send(_READY)

    def _protocol(self, loop: asyncio.AbstractEventLoop) -> asyncio.Protocol:
        # The arguments uvicorn's own create_server passes its protocol class.
        protocol: asyncio.Protocol = self.config.http_protocol_class(  # type: ignore[call-arg]
            config=self.config,
            server_state=self.server_state,
            app_state=self.lifespan.state,
            _loop=loop,
        )
        return protocol

    def _receive(self, loop: asyncio.AbstractEventLoop) -> None:
        try:
            message, fds, _, _ = socket.recv_fds(self.channel, 16, 16)
        except BlockingIOError:
            return
        except OSError:
            message, fds = b"", []
        if not message and not fds:  # the parent is gone
            loop.remove_reader(self.channel.fileno())
            self.should_exit = True
            return
        for fd in fds:
            connection = socket.socket(fileno=fd)
            connection.setblocking(False)
            task = loop.create_task(
                loop.connect_accepted_socket(lambda: self._protocol(loop), connection)
            )
            task.add_done_callback(_log_failure)

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        """Take no more connections, then uvicorn's graceful shutdown."""
        with contextlib.suppress(ValueError, OSError):
            asyncio.get_running_loop().remove_reader(self.channel.fileno())
        await super().shutdown(sockets)


def _log_failure(task: asyncio.Task[Any]) -> None:
    if not task.cancelled() and task.exception() is not None:
        log.warning("could not serve a handed-over connection: %s", task.exception())


def _worker(config: uvicorn.Config, channel: socket.socket, parent: int) -> None:
    """The body of a worker process: one uvicorn server fed by ``channel`` until
    SIGTERM/SIGINT or until the channel closes."""
    _die_with_parent(parent)
    config.configure_logging()
    # SIGINT (a terminal's Ctrl-C reaches the workers too) ends the server without a traceback.
    with contextlib.suppress(KeyboardInterrupt):
        HandedServer(config, channel).run()


class Supervisor:
    """``workers`` worker processes, restarted when they die, stopped on SIGTERM/SIGINT; a
    thread accepts on ``listener`` and deals the connections to the started workers in turn."""

    def __init__(
        self,
        config: uvicorn.Config,
        listener: socket.socket,
        workers: int,
        stop_timeout: float = STOP_TIMEOUT,
    ) -> None:
        self.config = config
        self.listener = listener
        self.stop_timeout = stop_timeout
        self.workers: list[BaseProcess | None] = [None] * workers
        self._channels: list[socket.socket | None] = [None] * workers
        self._ready = [False] * workers
        self._started = [0.0] * workers
        self._signals: list[int] = []
        self._turn = 0
        self._changed = threading.Condition()
        self._stopping = False
        self._acceptor: threading.Thread | None = None

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._signals.append(signum)

    def _start(self, slot: int) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        process = _spawn.Process(
            target=_worker, args=(self.config, theirs, os.getpid()), name=f"ipalm-worker-{slot}"
        )
        process.start()
        theirs.close()  # the child has its own copy now
        with self._changed:
            old = self._channels[slot]
            self._channels[slot], self._ready[slot] = ours, False
        if old is not None:
            old.close()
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
            for slot in range(len(self.workers)):
                self._start(slot)
            code = self._supervise()
        finally:
            self.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return code

    def _listen_once_all_started(self) -> None:
        if self._acceptor is None and all(self._ready):
            self.listener.listen(BACKLOG)
            self.listener.settimeout(0.2)  # so that the acceptor sees stop() soon
            self._acceptor = threading.Thread(target=self._accept, name="ipalm-accept")
            self._acceptor.start()

    def _read_channel(self, slot: int) -> None:
        """A worker said it started, or its end of the channel closed (it died)."""
        channel = self._channels[slot]
        if channel is None:
            return
        try:
            message = channel.recv(16)
        except OSError:
            message = b""
        with self._changed:
            self._ready[slot] = message == _READY
            if not message:
                channel.close()
                self._channels[slot] = None
            self._changed.notify_all()

    def _supervise(self) -> int:
        """Restart workers that exit until a signal arrives; the exit code."""
        while not self._signals:
            now = time.monotonic()
            alive = [p.sentinel for p in self.workers if p is not None and p.exitcode is None]
            channels = {c: slot for slot, c in enumerate(self._channels) if c is not None}
            pending = [
                self._started[slot] + RESTART_INTERVAL - now
                for slot, p in enumerate(self.workers)
                if p is None or p.exitcode is not None
            ]
            timeout = max(0.0, min([0.2, *pending]))
            for ready in wait([*alive, *channels], timeout):
                if isinstance(ready, socket.socket):
                    self._read_channel(channels[ready])
            self._listen_once_all_started()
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

    def _accept(self) -> None:
        """The acceptor thread: accept, hand over, until stop()."""
        while not self._stopping:
            try:
                connection, _ = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stopping:
                    return
                time.sleep(0.01)  # e.g. EMFILE: let the workers close some
                continue
            with connection:
                self._hand_over(connection)

    def _hand_over(self, connection: socket.socket) -> None:
        """Send ``connection`` to the next started worker in turn; while none is, wait."""
        while not self._stopping:
            with self._changed:
                slots = len(self._ready)
                order = [(self._turn + i) % slots for i in range(slots)]
                chosen = next((s for s in order if self._ready[s]), None)
                if chosen is None:
                    self._changed.wait(0.2)
                    continue
                self._turn = (chosen + 1) % slots
                channel = self._channels[chosen]
            try:
                if channel is not None:
                    socket.send_fds(channel, [b"C"], [connection.fileno()])
                    return
            except OSError:  # the worker died since: try the next one
                pass
            with self._changed:
                if self._channels[chosen] is channel:  # not already its replacement's
                    self._ready[chosen] = False

    def stop(self) -> None:
        """Stop accepting, SIGTERM every worker, wait up to ``stop_timeout`` seconds (a second
        signal: not at all), then kill the rest. Idempotent."""
        self._stopping = True
        if self._acceptor is not None:
            self._acceptor.join()
        self.listener.close()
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
        for channel in self._channels:
            if channel is not None:
                channel.close()


def serve_workers(host: str, port: int, workers: int, log_level: str) -> int:
    """Serve the app on ``host:port`` with ``workers`` processes, the parent dealing them the
    connections, until SIGTERM/SIGINT; the exit code. Falls back (with a warning) to uvicorn's
    own multi-worker mode, one shared socket, where connections cannot be handed over."""
    config = server_config(host, port, log_level)  # also configures the parent's logging
    if not handover_available():
        log.warning(
            "connections cannot be handed to workers here: uvicorn's workers share one socket,"
            " and connections may not spread over them"
        )
        uvicorn.run(APP, **serve_options(host, port, log_level, workers))
        return 0
    try:
        listener = bind_listener(host, port)
    except OSError as exc:
        log.error("cannot listen on %s:%d: %s", host, port, exc)
        return STARTUP_FAILURE
    log.info(
        "ipalm serve on http://%s:%d: %d worker processes, dealt the connections in turn"
        " (parent [%d])",
        host,
        listener.getsockname()[1],
        workers,
        os.getpid(),
    )
    return Supervisor(config, listener, workers).run()
