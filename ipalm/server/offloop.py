"""Event loops in background threads, for the requests too costly to run on the server's loop.

A costly GraphQL request (``ipalm.server.app``) runs in a thread so that the server's event
loop keeps answering (``/healthz`` among others). Running ``asyncio.run`` in a pool thread for
each such request made and closed an event loop every time: about 3 ms of CPU per request, more
than a detail query itself. Instead, a few loops run for the life of the process, each in its
own daemon thread, and a request's coroutine goes to the one with the fewest running now (so
that one long request does not hold up the others), in the caller's context variables.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextvars
import threading
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

#: How many background loops at most: requests on one loop share its thread.
LOOPS = 4


class _BackgroundLoop:
    """One event loop running in a daemon thread, with a count of its running coroutines."""

    def __init__(self, index: int) -> None:
        self.loop = asyncio.new_event_loop()
        self.running = 0
        self.thread = threading.Thread(
            target=self.loop.run_forever, name=f"ipalm-offloop-{index}", daemon=True
        )
        self.thread.start()

    def submit(
        self, coro: Coroutine[Any, Any, T], context: contextvars.Context
    ) -> concurrent.futures.Future[T]:
        """Run ``coro`` on this loop in ``context``; a future of its result (cancelling the
        future cancels the coroutine)."""
        done: concurrent.futures.Future[T] = concurrent.futures.Future()
        with _lock:
            self.running += 1

        def finished(task: asyncio.Task[T]) -> None:
            with _lock:
                self.running -= 1
            if done.cancelled():
                return
            if task.cancelled():
                done.cancel()
            elif (error := task.exception()) is not None:
                done.set_exception(error)
            else:
                done.set_result(task.result())

        def start() -> None:
            task = self.loop.create_task(coro, context=context)
            task.add_done_callback(finished)
            done.add_done_callback(
                lambda f: self.loop.call_soon_threadsafe(task.cancel) if f.cancelled() else None
            )

        self.loop.call_soon_threadsafe(start)
        return done


_loops: list[_BackgroundLoop] = []
_lock = threading.Lock()


def _least_busy() -> _BackgroundLoop:
    """The background loop with the fewest running coroutines (a new one while fewer than
    ``LOOPS`` exist and all are busy)."""
    with _lock:
        idle = [b for b in _loops if b.running == 0]
        if idle:
            return idle[0]
        if len(_loops) < LOOPS:
            _loops.append(_BackgroundLoop(len(_loops)))
            return _loops[-1]
        return min(_loops, key=lambda b: b.running)


async def run_off_loop(coro: Coroutine[Any, Any, T]) -> T:
    """Await ``coro`` run on a background loop, in a copy of the caller's context."""
    future = _least_busy().submit(coro, contextvars.copy_context())
    return await asyncio.wrap_future(future)
