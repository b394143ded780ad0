"""Acting with a network: one forward pass for all E·U agents, exploration on top.

    actor = NetworkActor(cfg, model)
    actor.load_weights(learner.policy_weights(), version=3)
    obs, info = env.reset(); actor.reset()
    actions = actor.act(obs, info)          # (E, U); actor.hidden is h_{t+1} afterwards
"""

from __future__ import annotations

import numpy as np
import torch

from sagmcs.config import Config
from sagmcs.core import Policy
from sagmcs.env.shield import allowed_actions, mask_blocked
from sagmcs.learning import schedules
from sagmcs.models import obs_to_torch


class NetworkActor(Policy):
    """Acts for a batched env with ε-multinomial over softmax(Q/α) (soft variants), ε-greedy over
    Q (DQN, DGN, -Soft) or sampling MAAC's actor. ``mode="eval"`` uses ε = 0. With
    ``model.action_shield`` every choice, exploration included, is among the actions the agent
    sees to be safe (:mod:`sagmcs.env.shield`)."""

    def __init__(self, cfg: Config, model: torch.nn.Module, seed: int | None = None,
                 mode: str = "train"):
        self.cfg = cfg
        self.model = model.eval()
        self.kind = cfg.model.kind
        self.soft = cfg.model.soft and self.kind == "ms_sdrgn"
        self.rng = np.random.default_rng(seed)
        self.mode = mode
        self.epsilon = 0.0 if mode == "eval" else cfg.learning.epsilon_start
        self.alpha = float(cfg.learning.alpha_init)
        self.version = 0
        self.hidden: torch.Tensor | None = None
        self.shield = bool(cfg.model.action_shield)

    def load_weights(self, weights: dict[str, torch.Tensor], version: int,
                     alpha: float | None = None) -> None:
        self.model.load_state_dict(weights)
        self.version = int(version)
        if alpha is not None:
            self.alpha = float(alpha)

    def set_progress(self, progress: float) -> None:
        """Exploration for a fraction ``progress`` of training done."""
        if self.mode == "eval":
            return
        ln = self.cfg.learning
        if self.soft or self.kind == "maac":
            self.epsilon = schedules.epsilon_soft(progress, ln.epsilon_start, ln.epsilon_soft_floor)
        else:
            self.epsilon = schedules.epsilon_greedy(progress, ln.epsilon_start, ln.epsilon_end,
                                                    ln.epsilon_decay_fraction)

    def reset(self) -> None:
        self.hidden = None

    def hidden_numpy(self, num_envs: int, num_agents: int) -> np.ndarray | None:
        """The hidden state the next act() will feed in, (E, U, H) float32 (zeros at start)."""
        size = getattr(self.model, "hidden_size", 0)
        if not size:
            return None
        if self.hidden is None:
            return np.zeros((num_envs, num_agents, size), dtype=np.float32)
        return self.hidden.numpy().astype(np.float32, copy=True)

    @torch.no_grad()
    def act(self, obs, info) -> np.ndarray:
        inp = obs_to_torch(obs, info["adjacency"])
        E, U = info["adjacency"].shape[:2]
        guide = (schedules.station_guide(obs["self"], self.cfg.learning.explore_to_station_below)
                 if self.epsilon > 0 else None)
        allowed = allowed_actions(self.cfg.env, obs) if self.shield else None
        if self.kind == "maac":
            logits, _ = self.model(inp, None)
            probs = torch.softmax(mask_blocked(logits, allowed), -1).numpy()
            return schedules.sample_epsilon_multinomial(probs, self.epsilon, self.rng, guide, allowed)
        hidden = self.hidden
        if hidden is None and getattr(self.model, "hidden_size", 0):
            hidden = self.model.initial_hidden(E, U)
        q, self.hidden = self.model(inp, hidden)
        q = mask_blocked(q, allowed)
        if self.soft:
            probs = torch.softmax(q / self.alpha, -1).double().numpy()
            return schedules.sample_epsilon_multinomial(probs, self.epsilon, self.rng, guide, allowed)
        return schedules.sample_epsilon_greedy(q.numpy(), self.epsilon, self.rng, guide, allowed)
