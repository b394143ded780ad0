"""A run's curves in TensorBoard (``tensorboard --logdir RUN_OR_EXPERIMENT_DIR``): every
training row and evaluation the run records also goes to ``<run>/tensorboard/`` as scalars
against the learner's updates. A resumed run drops the points logged after its checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: Training-row fields plotted (those present in a row), under ``train/``.
TRAINING_SCALARS = ("train_reward", "train_cfe", "epsilon", "alpha", "loss", "entropy",
                    "grad_norm", "q_mean", "td_abs_mean", "env_steps_per_s", "updates_per_s",
                    "policy_lag_mean")


class TensorBoardLog:
    def __init__(self, run_dir: str | Path, resume_updates: int | None = None):
        from torch.utils.tensorboard import SummaryWriter
        self.writer = SummaryWriter(str(Path(run_dir) / "tensorboard"), purge_step=resume_updates)

    def training(self, row: dict[str, Any]) -> None:
        step = int(row["updates"])
        for name in TRAINING_SCALARS:
            value = row.get(name)
            if isinstance(value, (int, float)) and value == value:
                self.writer.add_scalar(f"train/{name}", value, step)
        self.writer.add_scalar("train/episodes", row["episode"], step)

    def evaluation(self, record: dict[str, Any]) -> None:
        step = int(record["updates"])
        for name, value in record.items():
            if isinstance(value, dict) and "mean" in value:
                self.writer.add_scalar(f"eval/{name}", value["mean"], step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


__all__ = ["TensorBoardLog"]
