"""The training thread count: --threads, OMP_NUM_THREADS, else the cores idle at the start."""

import os

import psutil
import pytest
import torch

from sagmcs.train import threads


@pytest.mark.parametrize("load, expected", [([3.0, 4.0], 2), ([97.0, 2.0], 1), ([99.0, 99.0], 1)])
def test_free_cores_leave_out_the_busy_ones_and_keep_at_least_one(monkeypatch, load, expected):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(psutil, "cpu_percent", lambda interval, percpu: load)
    assert threads.free_cores() == expected


def test_free_cores_count_only_the_cores_this_process_may_run_on(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {1, 3})
    monkeypatch.setattr(psutil, "cpu_percent", lambda interval, percpu: [0.0, 0.0, 90.0, 0.0])
    assert threads.free_cores() == 2
    monkeypatch.setattr(psutil, "cpu_percent", lambda interval, percpu: [0.0, 90.0, 0.0, 0.0])
    assert threads.free_cores() == 1


def test_threads_asked_for_come_first_then_omp_num_threads(monkeypatch):
    monkeypatch.setattr(threads, "free_cores", lambda: 7)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert threads.training_threads(None) == 7
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert threads.training_threads(None) == 3 and threads.training_threads(2) == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "many")
    assert threads.training_threads(None) == 7


@pytest.mark.parametrize("argv, expected", [(["--threads", "1"], 1), ([], 2)])
def test_serial_train_runs_with_the_thread_count(monkeypatch, argv, expected):
    import sagmcs.train.serial
    from sagmcs.cli import main
    seen = []
    monkeypatch.setattr(threads, "free_cores", lambda: 2)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)

    def capture(*args, **kwargs):
        seen.append(torch.get_num_threads())
        raise OSError(28, "stop here")

    before = torch.get_num_threads()
    monkeypatch.setattr(sagmcs.train.serial, "train_serial", capture)
    try:
        assert main(["train", "--serial", "--preset", "tiny", "--json", *argv]) == 1
    finally:
        torch.set_num_threads(before)
    assert seen == [expected]


def test_bad_thread_counts_are_one_line(capsys):
    from services.cli import main
    with pytest.raises(SystemExit) as stop:
        main(["train", "--serial", "--preset", "tiny", "--threads", "0"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1
