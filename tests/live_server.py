"""A real uvicorn on 127.0.0.1, in a thread of the test process, over a store opened from its URL.

The same app as ``ipalm serve`` (``create_app`` over its own store object, so its caches only see
other writers' changes as a separate server would), without the 2-3 s of a new interpreter's
imports. Tests of the server process itself (start-up, workers, signals, crashes) use
``ipalm.server.launch.serve`` or ``tests.server_process`` instead.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import uvicorn

from ipalm.schema.settings import Settings
from ipalm.server.app import create_app
from ipalm.server.launch import free_port
from ipalm.server.workers import proxy_options


@contextmanager
def serve_in_thread(
    url: str, files: Path, timeout: float = 180.0, settings: Settings | None = None, **options: Any
) -> Iterator[str]:
    """Serve the store at ``url`` (files under ``files``) on a free port; yield the base URL
    once uvicorn has started, stop it afterwards.

    ``settings`` are the app's (their store and files are replaced by ``url`` and ``files``);
    uvicorn trusts forwarded headers as ``ipalm serve`` does; ``options`` add uvicorn options.
    """
    port = free_port()
    settings = replace(settings or Settings(), store_url=url, files_dir=str(files))
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host="127.0.0.1",
        port=port,
        server_header=False,
        **{"log_level": "warning", **proxy_options(settings), **options},
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name=f"uvicorn-{port}", daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout
    try:
        # (seeding an empty Neo4j store at start takes tens of seconds on a loaded machine)
        while not server.started:
            if not thread.is_alive():
                raise RuntimeError("uvicorn stopped before it started")
            if time.monotonic() > deadline:
                raise RuntimeError(f"uvicorn did not start in {timeout} s")
            time.sleep(0.01)
        yield f"http://127.0.0.1:{port}"
    finally:
        # also when it did not start: a server left seeding would write into the next test's
        # store
        server.should_exit = True
        thread.join(timeout=30)
