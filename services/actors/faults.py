"""Fault injection for chaos tests and drills; off unless ``SAGMCS_FAULT`` is set.

``SAGMCS_FAULT=rollout:3`` makes each rollout actor's 3rd ``run`` call raise
:class:`InjectedFault`, ``learner:N`` the learner's N-th ``train`` call, ``shard:N`` each replay
shard's N-th ``stats`` call that finds steps in it, ``evaluator:N`` the evaluator's N-th
``evaluate`` call and ``evaluator-start:1`` its constructor: a bug-type exception inside a Ray
task, as opposed to a crash (which the tests produce by killing a process).
The driver then stops training, writes a final checkpoint and reports the component and error.
"""

from __future__ import annotations

import os


class InjectedFault(RuntimeError):
    """Raised by a :class:`FaultPoint` when ``SAGMCS_FAULT`` names it."""


class FaultPoint:
    def __init__(self, component: str):
        name, _, call = os.environ.get("SAGMCS_FAULT", "").partition(":")
        self.at = int(call) if name == component and call.isdigit() else 0
        self.calls = 0

    def tick(self) -> None:
        self.calls += 1
        if self.calls == self.at:
            raise InjectedFault(f"injected by SAGMCS_FAULT at call {self.calls}")


__all__ = ["FaultPoint", "InjectedFault"]
