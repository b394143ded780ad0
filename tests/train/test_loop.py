"""The training loop's bookkeeping of best.pt: it is written for every evaluation at least as
good as the one whose weights it holds, and a save that failed is tried again; with
``eval.keep_policies`` every evaluated policy is kept as well."""

from sagmcs.config import load_config
from sagmcs.train.loop import TrainingLoop
from sagmcs.train.rundir import RunDir


def summary(cfe: float) -> dict:
    return {"cfe": {"mean": cfe, "std": 0.0}, "reward": {"mean": 0.0, "std": 0.0}}


def _loop(tmp_path, *overrides: str) -> TrainingLoop:
    run = RunDir(tmp_path / "run")
    run.prepare(load_config("tiny", list(overrides)), resume=False)
    return TrainingLoop(load_config("tiny", list(overrides)), run)


def test_best_is_saved_for_each_new_best_only(tmp_path):
    loop, saved = _loop(tmp_path), []
    for version, cfe in enumerate([0.5, 0.4, 0.6, 0.6, 0.55], start=1):
        loop.record_evaluation(summary(cfe), version, lambda r, name: saved.append(r["updates"]))
    assert saved == [1, 3, 4]


def test_a_failed_save_is_tried_again_at_the_next_evaluation(tmp_path):
    """A distributed run's evaluator can die while it writes best.pt: the next evaluation is
    then saved even with a lower CFE, so the run is not left without best.pt."""
    loop, saved = _loop(tmp_path), []

    def save(record, name):
        if record["updates"] == 1:
            return False                                   # the evaluator died meanwhile
        saved.append(record["updates"])
        return True
    for version, cfe in enumerate([0.7, 0.5, 0.45, 0.6], start=1):
        loop.record_evaluation(summary(cfe), version, save)
    assert saved == [2, 4]
    assert loop.best_saved == 0.6


def test_a_resumed_run_without_best_pt_writes_it_at_its_next_evaluation(tmp_path):
    loop = _loop(tmp_path)
    loop.record_evaluation(summary(0.8), 1, lambda r, name: False)
    again = TrainingLoop(load_config("tiny"), loop.run)            # resumed: no best.pt on disk
    assert again.best_saved is None
    saved = []
    again.record_evaluation(summary(0.3), 2, lambda r, name: saved.append(r["updates"]))
    assert saved == [2]
    (loop.run.checkpoints / "best.pt").write_bytes(b"")
    assert TrainingLoop(load_config("tiny"), loop.run).best_saved == 0.8


def test_keep_policies_saves_every_evaluated_policy_by_its_updates(tmp_path):
    saved = []
    plain = _loop(tmp_path / "plain")
    plain.record_evaluation(summary(0.5), 200, lambda r, name: saved.append(name))
    assert saved == ["best.pt"]
    saved.clear()
    loop = _loop(tmp_path / "keep", "eval.keep_policies=true")
    for version, cfe in ((200, 0.5), (400, 0.4), (600, 0.6)):
        loop.record_evaluation(summary(cfe), version, lambda r, name: saved.append(name))
    assert saved == ["evaluated/u0000200.pt", "best.pt", "evaluated/u0000400.pt",
                     "evaluated/u0000600.pt", "best.pt"]
