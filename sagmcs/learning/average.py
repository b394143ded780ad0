"""Polyak averaging of the policy (``learning.policy_average``): an exponential moving average of
the online network's weights, which evaluations score and checkpoints keep as the policy, while
acting and the Q-targets go on with the online weights.

    average = PolicyAverage.of(cfg, model)        # None when learning.policy_average is 0
    optimizer.step(); average.update(model)        # after every update
    weights = average.weights()                    # CPU copy, keyed as the network's
"""

from __future__ import annotations

from typing import Any

import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from sagmcs.config import Config


class PolicyAverage:
    """An exponential moving average of a network's weights (``learning.policy_average``), by
    ``torch.optim.swa_utils``: the first :meth:`update` copies the network, each later one moves
    the average a ``1 − decay`` step toward it."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.net = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)
        self.net.requires_grad_(False)

    @classmethod
    def of(cls, cfg: Config, model: torch.nn.Module) -> "PolicyAverage | None":
        decay = cfg.learning.policy_average
        return cls(model, decay) if decay > 0 else None

    def update(self, model: torch.nn.Module) -> None:
        self.net.update_parameters(model)

    def weights(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().to("cpu", copy=True) for k, v in self.net.module.state_dict().items()}

    def state_dict(self) -> dict[str, Any]:
        """``policy`` (the averaged weights, keyed as the network's) and how many updates it holds."""
        return {"policy": self.net.module.state_dict(), "policy_averaged": self.net.n_averaged.clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """What :meth:`state_dict` gave; a state without an average (an older checkpoint, or one
        written without ``learning.policy_average``) starts it afresh at the next update."""
        if "policy" in state:
            self.net.module.load_state_dict(state["policy"])
            self.net.n_averaged.copy_(state["policy_averaged"])
        else:
            self.net.n_averaged.zero_()


__all__ = ["PolicyAverage"]
