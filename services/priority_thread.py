"""One thread that runs the calls handed to it by priority: the lowest number first, in the order
they came among equals. A replay shard's torch work goes through one (DESIGN §4.1): the target
network's loads first, then the values the learner is about to train on, then those of the
batches rendered ahead.

    thread = PriorityThread("targets", initializer=lambda: torch.set_num_threads(1))
    values = await thread.run(1, targets.values_of, batch, rows, version)   # from a coroutine
"""

from __future__ import annotations

import asyncio
import itertools
import queue
import threading
from concurrent.futures import Future
from typing import Any, Callable


class PriorityThread:
    def __init__(self, name: str, initializer: Callable[[], Any] | None = None):
        self.queue: queue.PriorityQueue = queue.PriorityQueue()
        self.order = itertools.count()
        self.thread = threading.Thread(target=self._serve, args=(initializer,), name=name,
                                       daemon=True)
        self.thread.start()

    def submit(self, priority: int, fn: Callable, *args) -> Future:
        """``fn(*args)`` on the thread, after every call of a lower ``priority`` number and every
        earlier one of the same; its future."""
        future: Future = Future()
        self.queue.put((int(priority), next(self.order), future, fn, args))
        return future

    async def run(self, priority: int, fn: Callable, *args):
        """:meth:`submit`, awaited."""
        return await asyncio.wrap_future(self.submit(priority, fn, *args))

    def _serve(self, initializer) -> None:
        if initializer is not None:
            initializer()
        while True:
            _, _, future, fn, args = self.queue.get()
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(fn(*args))
            except BaseException as error:        # handed to the caller, as an executor does
                future.set_exception(error)


__all__ = ["PriorityThread"]
