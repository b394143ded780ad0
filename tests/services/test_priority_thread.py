"""services.priority_thread: calls run by priority, in arrival order among equals."""

from __future__ import annotations

import asyncio
import threading

import pytest

from services.priority_thread import PriorityThread


def test_calls_run_lowest_priority_number_first_and_in_order_among_equals():
    thread, gate, ran = PriorityThread("test"), threading.Event(), []
    first = thread.submit(0, gate.wait, 10)              # holds the thread while the rest queue
    futures = [thread.submit(p, ran.append, name)
               for p, name in [(2, "ahead-1"), (1, "waited-1"), (2, "ahead-2"), (0, "load"),
                               (1, "waited-2")]]
    gate.set()
    assert first.result(10) is True
    for f in futures:
        f.result(10)
    assert ran == ["load", "waited-1", "waited-2", "ahead-1", "ahead-2"]
    assert thread.thread.name == "test"


def test_a_call_that_raises_hands_its_error_to_the_caller_and_the_thread_goes_on():
    thread = PriorityThread("test", initializer=lambda: None)

    async def both():
        with pytest.raises(ZeroDivisionError):
            await thread.run(1, lambda: 1 / 0)
        return await thread.run(1, sum, [1, 2])
    assert asyncio.run(both()) == 3
