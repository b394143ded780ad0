"""services.run.placement: the core plan, and pinning a real process's threads by pid."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.run.placement import CorePlan, learner_threads, pin, renice, split_cores
from sagmcs.config import load_config

needs_two_cores = pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="pinning is checked on a machine with two cores or more")


def test_two_cores_give_the_learner_one_and_the_rest_the_other():
    assert split_cores([1, 0], 2) == CorePlan(learner=(0,), others=(1,))
    assert split_cores([0, 1], 1) == CorePlan(learner=(0,), others=(1,))


def test_more_actors_keep_more_cores_and_explicit_threads_win():
    assert split_cores(list(range(16)), 8) == CorePlan(tuple(range(12)), tuple(range(12, 16)))
    assert split_cores(list(range(4)), 2, learner_threads=3) == CorePlan((0, 1, 2), (3,))


@pytest.mark.parametrize("cpus, actors, threads", [([0], 2, 0), ([0, 1], 2, 2), ([0, 1], 2, 5),
                                                    ([0, 1, 2], 8, 0)])
def test_no_plan_when_one_side_would_get_no_core(cpus, actors, threads):
    # ([0, 1, 2], 8): 8 actors want 4 cores, so the learner would get none
    assert split_cores(cpus, actors, threads) is None


def test_the_learner_runs_a_thread_per_core_of_its_plan():
    cfg = load_config("small")
    assert learner_threads(cfg, CorePlan((0, 1, 2), (3,))) == 3
    assert learner_threads(cfg, None) == (os.cpu_count() or 1)
    assert learner_threads(load_config("small", ["services.learner_threads=3"]), None) == 3


@needs_two_cores
def test_pin_moves_every_thread_of_a_running_process():
    child = subprocess.Popen([sys.executable, "-c",
                              "import threading, time\n"
                              "threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n"
                              "print('ready', flush=True); time.sleep(30)"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        core = max(os.sched_getaffinity(0))
        assert pin(child.pid, (core,))
        tids = os.listdir(Path("/proc") / str(child.pid) / "task")
        assert len(tids) >= 2
        assert all(os.sched_getaffinity(int(t)) == {core} for t in tids)
    finally:
        child.kill()
        child.wait()
    time.sleep(0.05)
    assert not pin(child.pid, (0,))            # gone
    assert not pin(None, (0,))



def test_renice_sets_every_thread_of_a_process_where_permitted():
    child = subprocess.Popen([sys.executable, "-c", "import os, threading, time; os.nice(10); "
                              "threading.Thread(target=time.sleep, args=(30,)).start(); "
                              "print('ready', flush=True); time.sleep(30)"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        tids = [int(t) for t in os.listdir(f"/proc/{child.pid}/task")]
        assert len(tids) >= 2 and {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {10}
        done = renice(child.pid, 5)                 # raising a priority needs CAP_SYS_NICE
        if os.geteuid() == 0:
            assert done
        expected = 5 if done else 10
        assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {expected}
        assert renice(child.pid, 12) is True        # lowering one is always allowed
        assert {os.getpriority(os.PRIO_PROCESS, t) for t in tids} == {12}
    finally:
        child.kill()
        child.wait()
    assert renice(child.pid, 0) is False and renice(None, 0) is False    # gone: nothing to set
