"""The supervision rules of services/run/supervision.py (DESIGN §4.5), call by call: which failures
count a restart, when a component is re-created, what a recovered call resets. The handles here
are plain objects (re-creation kills only Ray actors, so no cluster starts); the kills of real
actors are tests/services/test_ray_training.py and test_chaos.py."""

import itertools

import pytest
import ray.exceptions

from services.run.supervision import MAX_FAILURES, Component, TaskFailed, TrainingFailed, \
    stop_after_failure
from sagmcs.train.loop import Counters


def component():
    made = itertools.count()
    return Component("shard-0", lambda: f"handle-{next(made)}")


def died():
    return ray.exceptions.ActorDiedError()


def unavailable():
    return ray.exceptions.ActorUnavailableError("the actor is restarting", None)


def test_seen_counts_a_restart_only_for_a_new_pid_of_a_running_actor():
    c = component()
    assert (c.state, c.pid, c.restarts) == ("starting", None, 0)
    c.seen(100)
    assert (c.state, c.pid, c.restarts) == ("running", 100, 0)
    c.seen(100)
    c.seen(None)                                # a result without a pid keeps the known one
    assert (c.pid, c.restarts) == (100, 0)
    c.seen(101)                                 # Ray restarted it between two of our calls
    assert (c.pid, c.restarts) == (101, 1)


def test_one_incident_counts_one_restart_and_a_second_death_recreates():
    c = component()
    c.seen(100)
    assert c.failed(died()) is False            # Ray restarts it under the same handle
    assert (c.state, c.pid, c.restarts, c.failures) == ("restarting", None, 1, 1)
    assert c.handle == "handle-0"
    assert c.failed(died()) is True             # Ray gave up on it: a new handle
    assert c.handle == "handle-1" and c.recreated == 1 and c.failures == 0
    assert c.restarts == 1                      # still one incident
    c.seen(200)                                 # the new actor answers: a new pid, no restart
    assert (c.state, c.pid, c.restarts) == ("running", 200, 1)
    assert c.row() == {"name": "shard-0", "state": "running", "pid": 200, "restarts": 1,
                       "recreated": 1}


def test_an_unavailable_actor_is_waited_for_up_to_max_failures():
    c = component()
    c.seen(100)
    for i in range(1, MAX_FAILURES):
        assert c.failed(unavailable()) is False, i     # restarting: the same handle recovers
    assert c.failures == MAX_FAILURES - 1 and c.recreated == 0 and c.restarts == 1
    assert c.failed(unavailable()) is True
    assert c.recreated == 1 and c.failures == 0


def test_any_error_max_failures_times_in_a_row_recreates():
    c = component()
    for _ in range(MAX_FAILURES - 1):
        assert c.failed(TimeoutError("slow")) is False
    assert c.failed(None) is True and c.recreated == 1


def test_a_recovered_call_resets_the_failures_and_a_new_incident_counts_again():
    c = component()
    c.seen(100)
    c.failed(died())
    c.seen(100)                                 # it answered again: the incident is over
    assert c.failures == 0 and c.state == "running"
    assert c.failed(died()) is False            # one death of a new incident: no re-creation
    assert c.restarts == 2 and c.recreated == 0


def test_a_failing_learner_keeps_the_periodic_checkpoint():
    learner = Component("learner", lambda: "learner-handle")
    saved = []
    counters = Counters(episodes=12, updates=30)
    with pytest.raises(TrainingFailed) as err:
        stop_after_failure(TaskFailed(learner, ValueError("nan in the loss")), learner, counters,
                           lambda: saved.append(True))
    assert not saved
    message = str(err.value)
    assert message.startswith("learner failed: ValueError: nan in the loss")
    assert "the last periodic checkpoint is kept" in message
    assert "12 episodes, 30 updates" in message
