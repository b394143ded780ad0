"""The run directory: torn last lines of the JSON-lines records, refused resumes and OS errors at
start-up (one RunDirError line, nothing left half-made)."""

import errno
import json
import os
import re

import pytest

from sagmcs.config import load_config
from sagmcs.train import rundir as rundir_module
from sagmcs.train.rundir import TORN_SUFFIX, RunDir, RunDirError, read_jsonl


def record(updates):
    return {"step": 10 * updates, "updates": updates, "cfe": {"mean": 0.5, "std": 0.1}}


def test_a_torn_last_line_is_set_aside_not_glued_to(tmp_path):
    run = RunDir(tmp_path)
    run.append_evaluation(record(8))
    with open(run.evaluations_file, "a") as f:     # a kill in the middle of the next write
        f.write(json.dumps(record(16))[:20])
    assert run.read_evaluations() == [record(8)]   # readers skip the torn last line
    run.append_evaluation(record(24))
    text = run.evaluations_file.read_text()
    assert text.endswith("\n") and [json.loads(x) for x in text.splitlines()] == [record(8),
                                                                               record(24)]
    assert run.read_evaluations() == [record(8), record(24)]
    torn = tmp_path / ("evaluations.jsonl" + TORN_SUFFIX)
    assert torn.read_text() == json.dumps(record(16))[:20] + "\n"


def test_a_whole_record_without_its_newline_is_kept(tmp_path):
    run = RunDir(tmp_path)
    run.training_file.write_text(json.dumps({"episode": 1}) + "\n" + json.dumps({"episode": 2}))
    run.append_training({"episode": 3})
    assert read_jsonl(run.training_file) == [{"episode": 1}, {"episode": 2}, {"episode": 3}]
    assert not (tmp_path / ("training.jsonl" + TORN_SUFFIX)).exists()


def test_a_long_torn_file_without_any_newline(tmp_path):
    run = RunDir(tmp_path)
    run.training_file.write_bytes(b'{"x": "' + b"a" * 200_000)     # longer than one read
    run.append_training({"episode": 1})
    assert run.training_file.read_text() == '{"episode": 1}\n'
    assert (tmp_path / ("training.jsonl" + TORN_SUFFIX)).stat().st_size == 200_008


def test_readers_skip_undecodable_bytes(tmp_path):
    path = tmp_path / "evaluations.jsonl"
    path.write_bytes(json.dumps(record(8)).encode() + b"\n\xff\xfe garbage\n"
                     + json.dumps(record(16)).encode() + b"\n{\"step\": \xc3")
    assert read_jsonl(path) == [record(8), record(16)]


def quick_cfg():
    return load_config("tiny", ["env.episode_length=10"])


def test_resume_without_a_checkpoint_is_refused_and_leaves_the_records(tmp_path):
    run = RunDir(tmp_path / "run")
    run.prepare(quick_cfg(), resume=False)
    with pytest.raises(RunDirError, match="no checkpoint .*remove it to start over"):
        run.prepare(quick_cfg(), resume=True)
    run.append_evaluation(record(64))
    run.append_training({"episode": 8})
    before = run.evaluations_file.read_bytes(), run.training_file.read_bytes()
    with pytest.raises(RunDirError) as err:
        run.prepare(quick_cfg(), resume=True)
    message = str(err.value)
    assert "evaluations.jsonl, training.jsonl" in message and "no checkpoint" in message
    assert "another --run-dir" in message and "\n" not in message
    assert (run.evaluations_file.read_bytes(), run.training_file.read_bytes()) == before


def test_resuming_a_run_of_an_older_version_compares_with_what_that_version_ran(tmp_path):
    """A run stored before model.local_second_channels existed ran the paper's 32 channels;
    a resume asking for 16 (as paper-cpu did from f27571c to 3c033c9) is refused in one line
    naming the field, before config.json is touched (it was read as the request's 16 and
    overwritten, and only then did the checkpoint fail to load)."""
    from sagmcs.config import config_hash
    old = load_config("paper-cpu", ["model.local_second_channels=32"])
    stored = old.to_dict()
    del stored["model"]["local_second_channels"]
    run = RunDir(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)
    text = json.dumps({"config_hash": config_hash(old), **stored}, indent=2) + "\n"
    run.config_file.write_text(text)
    (run.checkpoints / "latest.pt").write_bytes(b"not read before the check")
    with pytest.raises(RunDirError, match=r"^--resume: model\.local_second_channels is 16 but "
                                          r"the run in .* used 32$"):
        run.prepare(load_config("paper-cpu", ["model.local_second_channels=16"]), resume=True)
    assert run.config_file.read_text() == text
    run.prepare(old, resume=True)           # the same run, asked for as it was: accepted


def test_a_run_dir_under_a_regular_file_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    message = f"cannot use {blocker / 'x'} (Not a directory"
    with pytest.raises(RunDirError, match=re.escape(message)):
        RunDir(blocker / "x").prepare(quick_cfg(), resume=False)
    assert blocker.read_text() == "not a directory"


def test_an_unwritable_run_dir_is_one_line_and_leaves_nothing(tmp_path, monkeypatch):
    def read_only(path, write):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(rundir_module, "atomic_write", read_only)
    with pytest.raises(RunDirError, match="cannot use .*new/run .*Read-only file system"):
        RunDir(tmp_path / "new" / "run").prepare(quick_cfg(), resume=False)
    assert os.listdir(tmp_path) == []              # the directories it made are gone again


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_run_dir_is_one_line(tmp_path):
    tmp_path.chmod(0o555)
    try:
        with pytest.raises(RunDirError, match="cannot use .*Permission denied"):
            RunDir(tmp_path / "run").prepare(quick_cfg(), resume=False)
    finally:
        tmp_path.chmod(0o755)


def test_discard_undoes_only_a_run_that_wrote_nothing(tmp_path):
    run = RunDir(tmp_path / "new" / "run")
    run.prepare(quick_cfg(), resume=False)
    run.discard()
    assert os.listdir(tmp_path) == []                # the directories it made went too
    (tmp_path / "run").mkdir()                       # one that was there stays
    run = RunDir(tmp_path / "run")
    run.prepare(quick_cfg(), resume=False)
    run.discard()
    assert os.listdir(run.path) == []
    run.prepare(quick_cfg(), resume=False)          # the same command can run again
    run.append_training({"episode": 1})
    run.discard()
    assert run.config_file.is_file()
