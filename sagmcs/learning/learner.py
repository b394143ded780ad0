"""Learners: own the online and target networks, the temperature and the optimisers, and turn
sampled batches into updates.

    learner = make_learner(cfg)
    for _ in range(num_updates):
        stats = learner.update(replay.sample(cfg.learning.batch_size))   # {"loss": …, "alpha": …}
    weights = learner.policy_weights()                                     # for actors
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from sagmcs.config import Config, ConfigError
from sagmcs.core import Learner
from sagmcs.env.physics import NUM_ACTIONS
from sagmcs.env.shield import allowed_actions, mask_blocked
from sagmcs.learning import losses
from sagmcs.learning.allocator import keep_freed_memory
from sagmcs.learning.average import PolicyAverage
from sagmcs.learning.group import GradientAverage, group_size
from sagmcs.models import build_model, obs_to_torch

GRAD_CLIP = 10.0


def learner_device(name: str) -> torch.device:
    """``learning.device`` as a torch device; ``cuda`` without a GPU is a one-line error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("learning.device: cuda, but torch sees no GPU here (torch "
                         f"{torch.__version__}); use auto or cpu")
    return torch.device(name)


def _to(array, device: torch.device, dtype=None) -> torch.Tensor:
    """A host array on ``device``: through pinned memory and a non-blocking copy on a GPU."""
    t = torch.from_numpy(np.ascontiguousarray(array))
    if dtype is not None:
        t = t.to(dtype)
    if device.type == "cpu":
        return t
    return t.pin_memory().to(device, non_blocking=True)


def _tensors(batch: dict[str, Any], device: torch.device = torch.device("cpu"), with_next: bool = True):
    """(inputs, hidden, next inputs, next hidden, actions, rewards, done) of a replay batch (the
    next ones None without ``with_next``)."""
    inp, hidden = _inputs(batch, "", device)
    next_inp, next_hidden = _inputs(batch, "next_", device) if with_next else (None, None)
    return (inp, hidden, next_inp, next_hidden, _to(batch["actions"], device, torch.long),
            _to(batch["rewards"], device, torch.float32), _to(batch["done"], device, torch.bool))


def _discount(batch: dict[str, Any], gamma: float, device: torch.device = torch.device("cpu")):
    """γ for 1-step batches, else the batch's per-sample γ^k (B, 1) of its n-step transitions."""
    if "discount" not in batch:
        return gamma
    return _to(np.asarray(batch["discount"], np.float32), device)[:, None]


def _inputs(batch: dict[str, Any], prefix: str, device: torch.device):
    obs = batch[f"{prefix}obs"]
    if device.type == "cpu":
        inp = obs_to_torch(obs, batch[f"{prefix}adjacency"])
    else:
        inp = {k: v.pin_memory().to(device, non_blocking=True)
               for k, v in obs_to_torch(obs, batch[f"{prefix}adjacency"]).items()}
    hidden = batch.get("next_hidden" if prefix else "hidden")
    return inp, (_to(hidden, device) if hidden is not None else None)


def _q_stats(q: torch.Tensor, actions: torch.Tensor, y: torch.Tensor) -> dict[str, float]:
    """Q statistics of a batch for training.jsonl: mean and std of Q over actions, mean of
    max_a Q, mean target and TD error of the taken actions (mean |δ| and max |δ|)."""
    taken = q.gather(-1, actions[..., None]).squeeze(-1)
    td = (y - taken).abs()
    return {"q_mean": float(q.mean()), "q_std": float(q.std()),
            "q_max_mean": float(q.max(-1).values.mean()), "target_mean": float(y.mean()),
            "td_abs_mean": float(td.mean()), "td_abs_max": float(td.max())}


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one pass over all parameters: about 7 % more updates/s on
    the small preset's learner than the per-parameter loop, docs/benchmarks.md); same maths."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def load_optimizer(optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """Loads a stored optimizer state and keeps this optimizer's kernel choice (states written
    before the fused kernel would otherwise turn it off)."""
    fused = [group.get("fused") for group in optimizer.param_groups]
    optimizer.load_state_dict(state)
    for group, flag in zip(optimizer.param_groups, fused):
        group["fused"] = flag


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` does bf16 arithmetic in hardware: a GPU with bf16 support, or a CPU with
    AMX tiles or AVX512-BF16. Elsewhere bf16 is emulated, about 10× slower than fp32 (measured on
    an AVX2 CPU, docs/benchmarks.md)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def resolve_precision(name: str, device: torch.device) -> str:
    """``learning.precision`` as run on ``device``: auto is bf16 where it is native, else fp32;
    an explicit bf16 where it is not native is refused with one line (ConfigError): emulated bf16
    is about 10× slower than fp32, and oneDNN's bf16 kernels (the fused conv) do not run on a CPU
    without AVX-512 at all."""
    if name == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if name == "bf16" and not native_bf16(device):
        raise ConfigError(f"learning.precision=bf16: {bf16_missing(device)}; use auto (fp32 "
                          "here) or fp32")
    return name


def bf16_missing(device: torch.device) -> str:
    """What ``device`` lacks for native bf16, in words (for the refusal and the benchmarks)."""
    if device.type == "cuda":
        return f"this GPU ({torch.cuda.get_device_name(device)}) has no bf16 support"
    return (f"this CPU (torch's capability {torch.backends.cpu.get_cpu_capability()}) has no bf16 "
            "arithmetic (AMX or AVX512-BF16)")


def check_precision(cfg: Config) -> str:
    """The precision ``cfg``'s learner will run, or its one-line refusal, at the command line
    before a run directory or a cluster is touched."""
    return resolve_precision(cfg.learning.precision, learner_device(cfg.learning.device))


def _autocast(precision: str, device: torch.device):
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def _cpu_copy(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A copy of ``module``'s state dict on the CPU (weights to hand to other processes)."""
    return {k: v.detach().to("cpu", copy=True) for k, v in module.state_dict().items()}


def target_q(model, batch: dict[str, Any], precision: str, device: torch.device) -> torch.Tensor:
    """``model``'s Q(s', ·) of the batch's next observations (float32), without gradients."""
    next_inp, next_hidden = _inputs(batch, "next_", device)
    with torch.no_grad(), _autocast(precision, device):
        next_q, _ = model(next_inp, next_hidden)
    return next_q.float()


class QLearner(Learner):
    """Soft-Q (ms-SDRGN and its ablations) or max-Q (DQN, DGN, -Soft) learning on joint
    transitions: every UAV of a sampled env step is one term of the loss."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        ln = cfg.learning
        self.soft = cfg.model.soft and cfg.model.kind == "ms_sdrgn"
        self.device = learner_device(ln.device)
        self.precision = resolve_precision(ln.precision, self.device)
        self.model = build_model(cfg.model, cfg.env).to(self.device)
        self.alpha = torch.nn.Parameter(torch.tensor(float(ln.alpha_init), device=self.device))
        # in a learner group: rank 0's initial weights, gradients averaged over the ranks
        self.averaged = GradientAverage([*self.model.parameters(), *([self.alpha] if self.soft else [])])
        self.ahead: tuple[dict[str, Any], torch.Tensor] | None = None   # (batch, its target values)
        self.ahead_used = 0               # updates that found their target values computed ahead
        self.group_goes_on = False        # every rank had its next batch at the last update
        self.target = copy.deepcopy(self.model).requires_grad_(False)
        self.average = PolicyAverage.of(cfg, self.model)
        self.optimizer = adam(self.model.parameters(), ln.lr)
        self.alpha_optimizer = torch.optim.Adam([self.alpha], lr=ln.alpha_lr)
        self.entropy_target = losses.target_entropy(NUM_ACTIONS, ln.target_entropy_fraction)
        self.updates = 0

    def target_values(self, batch: dict[str, Any]) -> torch.Tensor:
        """The target network's Q(s', ·) of ``batch`` (float32), what :meth:`update` bootstraps
        from: computed ahead (e.g. on another thread while an update runs) it gives the same
        update, as long as no target copy falls in between (:meth:`target_kept_by_next_update`)."""
        return target_q(self.target, batch, self.precision, self.device)

    @property
    def target_version(self) -> int:
        """How many times the target network has been copied from the online one."""
        return self.updates // self.cfg.learning.target_update_interval

    def target_weights(self) -> dict[str, torch.Tensor]:
        """A CPU copy of the target network's weights (for :class:`~sagmcs.learning.targets.TargetNetwork`)."""
        return _cpu_copy(self.target)

    @property
    def group_wait_s(self) -> float:
        return self.averaged.wait_s

    def target_kept_by_next_update(self) -> bool:
        """Whether the next :meth:`update` leaves the target network as it is (no copy after it)."""
        return (self.updates + 1) % self.cfg.learning.target_update_interval != 0

    def update(self, batch: dict[str, Any], next_q: torch.Tensor | None = None,
               ahead: dict[str, Any] | None = None) -> dict[str, float]:
        """One step; ``next_q``: :meth:`target_values` of ``batch`` when computed ahead;
        ``ahead``: the batch the next update will get, whose target values this one computes
        while the group averages its gradients (when no target copy falls in between). Giving
        it is this rank's vote to go on: afterwards :attr:`group_goes_on` says whether every
        rank gave one (the group's next update needs no :func:`group_agrees`)."""
        ln = self.cfg.learning
        if next_q is None and self.ahead is not None and self.ahead[0] is batch:
            next_q = self.ahead[1]
            self.ahead_used += 1
        self.ahead = None
        inp, hidden, next_inp, next_hidden, actions, rewards, done = _tensors(
            batch, self.device, with_next=next_q is None)
        rewards = rewards * ln.reward_scale

        with _autocast(self.precision, self.device):
            q, _ = self.model(inp, hidden)
            if next_q is None:
                with torch.no_grad():
                    next_q, _ = self.target(next_inp, next_hidden)
        q, next_q = q.float(), next_q.to(self.device).float()
        allowed = self._allowed(batch, "obs")
        next_q = mask_blocked(next_q, self._allowed(batch, "next_obs"))
        with torch.no_grad():
            alpha = self.alpha.detach()
            gamma = _discount(batch, ln.gamma, self.device)
            if self.soft:
                y = losses.soft_q_target(rewards, next_q, alpha, gamma, done)
            else:
                y = losses.max_q_target(rewards, next_q, gamma, done)
            mean_entropy = losses.entropy(mask_blocked(q.detach(), allowed) / alpha).mean()
        td_loss = losses.q_loss(q, actions, y)
        margin = self._demo_margin(batch, inp, q, actions)
        loss = td_loss if margin is None else td_loss + margin
        self.optimizer.zero_grad(set_to_none=True)
        self.alpha_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.soft:
            losses.temperature_loss(self.alpha, mean_entropy, self.entropy_target).backward()
        self.averaged.start(vote=ahead is not None)
        if ahead is not None and self.target_kept_by_next_update():
            self.ahead = ahead, self.target_values(ahead)
        self.group_goes_on = self.averaged.finish()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), GRAD_CLIP)
        self.optimizer.step()
        if self.average is not None:
            self.average.update(self.model)
        if self.soft:
            self.alpha_optimizer.step()
            losses.clamp_alpha_(self.alpha)

        self.updates += 1
        if self.updates % ln.target_update_interval == 0:
            self.target.load_state_dict(self.model.state_dict())
        extra = {} if margin is None else {"td_loss": float(td_loss.detach()),
                                           "demo_margin_loss": float(margin.detach())}
        return {"loss": float(loss.detach()), "alpha": self.temperature, "entropy": float(mean_entropy),
                "grad_norm": float(grad_norm), **_q_stats(q.detach(), actions, y), **extra}

    def _allowed(self, batch: dict[str, Any], key: str) -> np.ndarray | None:
        """The action shield's allowed actions of the batch's ``obs`` or ``next_obs`` (None when
        ``model.action_shield`` is off): bootstrap targets and the policy's entropy range over
        the actions the policy can take."""
        return allowed_actions(self.cfg.env, batch[key]) if self.cfg.model.action_shield else None

    def _demo_margin(self, batch, inp, q, actions):
        """DQfD's margin loss on the batch's demonstrated UAV-steps below learning.demo_margin_below
        battery, or None when the batch has no demonstrations or the margin is 0."""
        ln = self.cfg.learning
        if ln.demo_margin <= 0 or "demo" not in batch:
            return None
        demo = _to(np.asarray(batch["demo"], dtype=bool), self.device)[:, None]
        battery = inp["self"][..., 4]
        mask = demo & (battery < ln.demo_margin_below) if ln.demo_margin_below < 1 else \
            demo.expand_as(battery)
        return losses.margin_loss(q, actions, ln.demo_margin, mask)

    # ------------------------------------------------------------------ weights and state
    def policy_weights(self) -> dict[str, torch.Tensor]:
        return _cpu_copy(self.model)

    def evaluation_weights(self) -> dict[str, torch.Tensor]:
        return self.policy_weights() if self.average is None else self.average.weights()

    def state_dict(self) -> dict[str, Any]:
        state = {"model": self.model.state_dict(), "target": self.target.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "alpha": self.alpha.detach().clone(),
                 "alpha_optimizer": self.alpha_optimizer.state_dict(), "updates": self.updates}
        return state if self.average is None else {**state, **self.average.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.target.load_state_dict(state["target"])
        self.ahead = None
        load_optimizer(self.optimizer, state["optimizer"])
        with torch.no_grad():
            self.alpha.copy_(state["alpha"])
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.updates = int(state["updates"])
        if self.average is not None:
            self.average.load_state_dict(state)

    @property
    def temperature(self) -> float:
        return float(self.alpha.detach())

    def scheduled_optimizers(self):
        ln = self.cfg.learning
        return [(self.optimizer, ln.lr), (self.alpha_optimizer, ln.alpha_lr)]


class MaacLearner(Learner):
    """MAAC: decentralised soft actors and a centralised attention critic (Iqbal & Sha 2019),
    with a fixed entropy weight α = learning.alpha_init."""

    def __init__(self, cfg: Config):
        if group_size() > 1:
            raise ConfigError("services.num_learners: a learner group trains the Q learners "
                              "(ms_sdrgn, dgn, dqn); MAAC's actor and critic are called apart, "
                              "outside one data-parallel forward: use one learner")
        self.cfg = cfg
        ln = cfg.learning
        self.device = learner_device(ln.device)
        self.precision = resolve_precision(ln.precision, self.device)
        self.model = build_model(cfg.model, cfg.env).to(self.device)
        self.target = copy.deepcopy(self.model).requires_grad_(False)
        self.average = PolicyAverage.of(cfg, self.model)
        self.optimizer = adam(self.model.parameters(), ln.lr)
        self.alpha_value = float(ln.alpha_init)
        self.updates = 0

    def update(self, batch: dict[str, Any]) -> dict[str, float]:
        ln = self.cfg.learning
        inp, _, next_inp, _, actions, rewards, done = _tensors(batch, self.device)
        rewards = rewards * ln.reward_scale

        with torch.no_grad(), _autocast(self.precision, self.device):
            next_logits = self.target.actor(next_inp).float()
            next_actions = torch.distributions.Categorical(logits=next_logits).sample()
            next_q = self.target.critic(next_inp, next_actions).float()
        y = losses.maac_critic_target(rewards, next_q, next_logits, next_actions,
                                      self.alpha_value, _discount(batch, ln.gamma, self.device),
                                      done)
        with _autocast(self.precision, self.device):
            q_all = self.model.critic(inp, actions).float()
            logits = self.model.actor(inp).float()
        critic_loss = losses.q_loss(q_all, actions, y)
        policy_actions = torch.distributions.Categorical(logits=logits.detach()).sample()
        with torch.no_grad(), _autocast(self.precision, self.device):
            q_policy = self.model.critic(inp, policy_actions).float()
        actor_loss = losses.maac_actor_loss(logits, q_policy, policy_actions, self.alpha_value)

        self.optimizer.zero_grad(set_to_none=True)
        (critic_loss + actor_loss).backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), GRAD_CLIP)
        self.optimizer.step()
        if self.average is not None:
            self.average.update(self.model)
        self.updates += 1
        if self.updates % ln.target_update_interval == 0:
            self.target.load_state_dict(self.model.state_dict())
        return {"loss": float(critic_loss.detach()), "actor_loss": float(actor_loss.detach()),
                "alpha": self.alpha_value, "entropy": float(losses.entropy(logits.detach()).mean()),
                "grad_norm": float(grad_norm), **_q_stats(q_all.detach(), actions, y.detach())}

    def policy_weights(self) -> dict[str, torch.Tensor]:
        return _cpu_copy(self.model)

    def evaluation_weights(self) -> dict[str, torch.Tensor]:
        return self.policy_weights() if self.average is None else self.average.weights()

    def state_dict(self) -> dict[str, Any]:
        state = {"model": self.model.state_dict(), "target": self.target.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "updates": self.updates}
        return state if self.average is None else {**state, **self.average.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.target.load_state_dict(state["target"])
        load_optimizer(self.optimizer, state["optimizer"])
        self.updates = int(state["updates"])
        if self.average is not None:
            self.average.load_state_dict(state)

    @property
    def temperature(self) -> float:
        return self.alpha_value

    def scheduled_optimizers(self):
        return [(self.optimizer, self.cfg.learning.lr)]


def make_learner(cfg: Config) -> Learner:
    """The learner of ``cfg.model.kind``; the process's malloc then keeps freed memory (see
    :mod:`sagmcs.learning.allocator`)."""
    keep_freed_memory()
    return MaacLearner(cfg) if cfg.model.kind == "maac" else QLearner(cfg)
