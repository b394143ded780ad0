"""The learning maths (DESIGN §3): soft-Q targets and loss, the temperature update, the
deterministic max-Q loss and MAAC's actor and attention-critic losses. Pure torch functions on
(B, U, A) tensors; nothing here knows about models, replay or services."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

ALPHA_MIN = 1e-5


def soft_value(q: torch.Tensor, alpha: torch.Tensor | float) -> torch.Tensor:
    """V = α·logsumexp(Q/α) over the last axis (eq. 16)."""
    return alpha * torch.logsumexp(q / alpha, dim=-1)


def soft_policy(q: torch.Tensor, alpha: torch.Tensor | float) -> torch.Tensor:
    """π = softmax(Q/α) (eq. 13)."""
    return torch.softmax(q / alpha, dim=-1)


def entropy(logits: torch.Tensor) -> torch.Tensor:
    """H(softmax(logits)) over the last axis."""
    logp = torch.log_softmax(logits, dim=-1)
    return -(logp.exp() * logp).sum(-1)


def soft_q_target(reward: torch.Tensor, next_q_target: torch.Tensor, alpha: torch.Tensor | float,
                  gamma: float, done: torch.Tensor) -> torch.Tensor:
    """y = r + γ·(1 − done)·V'(o') with V' from the target network (eq. 16–17, γ restored).

    reward (B, U), next_q_target (B, U, A), done (B,) true only for real terminations: the
    time-limit end of an episode is a truncation and bootstraps."""
    keep = (~done).to(reward.dtype)[:, None]
    return reward + gamma * keep * soft_value(next_q_target, alpha)


def max_q_target(reward: torch.Tensor, next_q_target: torch.Tensor, gamma: float,
                 done: torch.Tensor) -> torch.Tensor:
    """y = r + γ·(1 − done)·max_a Q'(o', a) for DQN, DGN and the -Soft ablation."""
    keep = (~done).to(reward.dtype)[:, None]
    return reward + gamma * keep * next_q_target.max(-1).values


def q_loss(q: torch.Tensor, actions: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over batch and agents of (y − Q(o, a))²; the target carries no gradient."""
    taken = q.gather(-1, actions[..., None]).squeeze(-1)
    return F.mse_loss(taken, target.detach())


def margin_loss(q: torch.Tensor, expert_actions: torch.Tensor, margin: float,
                mask: torch.Tensor) -> torch.Tensor:
    """DQfD's large-margin loss, mean over the ``mask``-ed (B, U) entries of
    max_a[Q(s, a) + l·(a ≠ a_E)] − Q(s, a_E) (0 where nothing is masked): it is 0 once the
    expert's action leads every other by at least l, and pulls Q(s, a_E) up otherwise."""
    penalty = torch.full_like(q, float(margin)).scatter(-1, expert_actions[..., None], 0.0)
    expert = q.gather(-1, expert_actions[..., None]).squeeze(-1)
    gap = (q + penalty).max(-1).values - expert
    weight = mask.to(q.dtype)
    return (gap * weight).sum() / weight.sum().clamp(min=1.0)


def target_entropy(num_actions: int, fraction: float) -> float:
    """H_target = p_α·log |A|."""
    return fraction * math.log(num_actions)


def temperature_activation(alpha: torch.Tensor) -> torch.Tensor:
    """The reference implementation's piecewise f(α): it shrinks the step as α gets small."""
    return torch.where(alpha >= 1.0, 1.718 + alpha,
           torch.where(alpha > 0.1, torch.exp(alpha),
           torch.where(alpha > 0.01, 0.1 * torch.exp(alpha),
           torch.where(alpha > 0.001, 0.01 * torch.exp(alpha), 0.001 * torch.exp(alpha)))))


def temperature_loss(alpha: torch.Tensor, mean_entropy: torch.Tensor,
                     entropy_target: float) -> torch.Tensor:
    """f(α)·(E[H(π)] − H_target): minimising it raises α while the policy's entropy is below
    the target and lowers it while above (eq. 15), so the entropy approaches the target."""
    return temperature_activation(alpha) * (mean_entropy.detach() - entropy_target)


def clamp_alpha_(alpha: torch.nn.Parameter) -> None:
    with torch.no_grad():
        alpha.clamp_(min=ALPHA_MIN)


# ----------------------------------------------------------------------------------- MAAC

def maac_critic_target(reward: torch.Tensor, next_q: torch.Tensor, next_logits: torch.Tensor,
                       next_actions: torch.Tensor, alpha: float, gamma: float,
                       done: torch.Tensor) -> torch.Tensor:
    """y = r + γ·(Q'(o', a') − α·log π(a'|o')) with a' sampled from the target actors
    (Iqbal & Sha 2019). next_q (B, U, A) from the target critic given the others' a'."""
    keep = (~done).to(reward.dtype)[:, None]
    q_taken = next_q.gather(-1, next_actions[..., None]).squeeze(-1)
    logp = torch.log_softmax(next_logits, -1).gather(-1, next_actions[..., None]).squeeze(-1)
    return reward + gamma * keep * (q_taken - alpha * logp)


def maac_actor_loss(logits: torch.Tensor, q_all: torch.Tensor, actions: torch.Tensor,
                    alpha: float) -> torch.Tensor:
    """Policy gradient with the counterfactual baseline b = Σ_a π(a)·Q_i(a, a_−i) and an entropy
    bonus: mean of log π(a_i)·(α·log π(a_i) − (Q_i(a_i) − b)).detach()."""
    logp_all = torch.log_softmax(logits, -1)
    pi = logp_all.exp()
    baseline = (pi * q_all).sum(-1, keepdim=True)
    advantage = (q_all - baseline).gather(-1, actions[..., None]).squeeze(-1)
    logp = logp_all.gather(-1, actions[..., None]).squeeze(-1)
    return (logp * (alpha * logp - advantage).detach()).mean()
