"""Supervision of the service's actors (DESIGN §4.5): each :class:`Component` tracks one actor's
handle, pid, restarts and failures and re-creates it when Ray gave up on it; a component that
*raises* inside a task stops training through :func:`stop_after_failure`."""

from __future__ import annotations

from typing import Any, Callable

import ray

from sagmcs.train.loop import Counters
from services.run.placement import pin, renice

#: Errors that mean "the actor died" (or is restarting) for a call.
ACTOR_ERRORS = (ray.exceptions.RayActorError,)
#: Failed calls in a row after which a component is re-created whatever the error said.
MAX_FAILURES = 10


class TrainingFailed(RuntimeError):
    """A component raised inside a Ray task (a bug rather than a crash, which is restarted):
    training stopped; the message names the component, the error and the checkpoint kept."""


class TaskFailed(Exception):
    def __init__(self, component: "Component", error: BaseException):
        super().__init__(component.name)
        self.component, self.error = component, error


class Component:
    """One supervised actor: its handle, last known pid, restarts and consecutive failures."""

    def __init__(self, name: str, make: Callable[[], Any], cpus: tuple[int, ...] | None = None,
                 nice: int | None = None):
        self.name, self.make = name, make
        self.cpus = cpus
        """Cores its process is pinned to, again whenever a new pid shows (None: not pinned)."""
        self.nice = nice
        """Niceness its process is set to, again whenever a new pid shows (None: Ray's)."""
        self.handle = make()
        self.pid: int | None = None
        self.rank_pids: list[int] = []
        """Pids of the processes that live and die with this one (a learner group's other ranks)."""
        self.restarts = 0
        self.failures = 0
        self.recreated = 0
        self.state = "starting"

    def seen(self, pid: int | None) -> None:
        if pid is not None and self.pid is not None and pid != self.pid and self.state == "running":
            self.restarts += 1          # restarted by Ray between two calls of ours
        if pid is not None and pid != self.pid and self.cpus:
            pin(pid, self.cpus)
        if pid is not None and pid != self.pid and self.nice is not None:
            renice(pid, self.nice)
        if pid is not None:
            self.pid = pid
        self.failures = 0
        self.state = "running"

    def failed(self, exc: BaseException | None = None) -> bool:
        """Notes a failed call. The first failure of an incident counts one restart (Ray restarts
        the actor under the same handle); the handle is re-created when Ray gave up on it (an
        ``ActorDiedError`` again after the first failure, or many failures in a row). Returns True
        when the handle was re-created."""
        if self.state != "restarting":
            self.restarts += 1
        self.failures += 1
        self.pid = None
        self.rank_pids = []
        self.state = "restarting"
        died = isinstance(exc, ray.exceptions.ActorDiedError) and \
            not isinstance(exc, ray.exceptions.ActorUnavailableError)
        if (died and self.failures >= 2) or self.failures >= MAX_FAILURES:
            self.recreate()
            return True
        return False

    def recreate(self) -> None:
        """Kills the actor (if Ray has not) and makes a new one under a new handle."""
        if isinstance(self.handle, ray.actor.ActorHandle):
            try:
                ray.kill(self.handle, no_restart=True)
            except Exception:       # already gone
                pass
        self.handle = self.make()
        self.failures = 0
        self.recreated += 1

    def row(self) -> dict[str, Any]:
        return {"name": self.name, "state": self.state, "pid": self.pid or 0,
                "restarts": self.restarts, "recreated": self.recreated}

    def rows(self) -> list[dict[str, Any]]:
        """:meth:`row`, then one row per other rank (``learner-rank1`` …: its pid, the group's
        state and restarts, since the ranks restart together)."""
        ranks = [{**self.row(), "name": f"{self.name}-rank{r}", "pid": pid}
                 for r, pid in enumerate(self.rank_pids, start=1)]
        return [self.row(), *ranks]


def stop_after_failure(failed: TaskFailed, learner: Component, counters: Counters,
                        save: Callable[[], None]) -> None:
    """Writes the final checkpoint (unless the learner itself failed: its state may be half
    updated, so the last periodic checkpoint stays) and raises :class:`TrainingFailed`."""
    cause = getattr(failed.error, "cause", None) or failed.error
    message = f"{failed.component.name} failed: {type(cause).__name__}: {cause}"
    kept = "the last periodic checkpoint is kept"
    if failed.component is not learner:
        try:
            counters.weights_version = ray.get(learner.handle.publish.remote(), timeout=120)
            save()
            kept = "final checkpoint written"
        except ray.exceptions.RayError:
            pass
    raise TrainingFailed(f"{message} ({kept}; training stopped at {counters.episodes} episodes, "
                         f"{counters.updates} updates)") from None


__all__ = ["ACTOR_ERRORS", "Component", "TaskFailed", "TrainingFailed", "stop_after_failure"]
