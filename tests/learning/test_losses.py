"""Soft-Q maths against hand computation (DESIGN §3)."""

import math

import numpy as np
import pytest
import torch

from sagmcs.learning import losses


def test_soft_value_and_policy_by_hand():
    q = torch.tensor([[[1.0, 2.0, 0.0]]])
    alpha = 0.5
    v = losses.soft_value(q, alpha)
    expected = 0.5 * math.log(math.exp(2) + math.exp(4) + math.exp(0))
    assert v.item() == pytest.approx(expected, rel=1e-6)
    pi = losses.soft_policy(q, alpha)[0, 0]
    z = math.exp(2) + math.exp(4) + 1
    assert pi.tolist() == pytest.approx([math.exp(2) / z, math.exp(4) / z, 1 / z], rel=1e-6)
    # α → 0 recovers the max, large α the mean plus α·log|A|.
    assert losses.soft_value(q, 1e-3).item() == pytest.approx(2.0, abs=1e-3)


def test_soft_q_target_and_loss_by_hand():
    reward = torch.tensor([[1.0, -1.0]])
    next_q = torch.tensor([[[0.0, 1.0], [2.0, 2.0]]])
    done = torch.tensor([False])
    alpha, gamma = 1.0, 0.9
    y = losses.soft_q_target(reward, next_q, alpha, gamma, done)
    v0 = math.log(1 + math.e)
    v1 = 2 + math.log(2)
    assert y.tolist()[0] == pytest.approx([1 + 0.9 * v0, -1 + 0.9 * v1], rel=1e-6)
    # A real termination does not bootstrap; a truncation (done=False) does.
    y_done = losses.soft_q_target(reward, next_q, alpha, gamma, torch.tensor([True]))
    assert y_done.tolist()[0] == [1.0, -1.0]
    q = torch.tensor([[[0.5, 0.0], [0.0, 3.0]]], requires_grad=True)
    actions = torch.tensor([[0, 1]])
    loss = losses.q_loss(q, actions, y)
    expected = ((y[0, 0] - 0.5) ** 2 + (y[0, 1] - 3.0) ** 2) / 2
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    loss.backward()
    assert q.grad[0, 0, 1] == 0 and q.grad[0, 1, 0] == 0  # only taken actions get gradient


def test_max_q_target():
    y = losses.max_q_target(torch.tensor([[0.5]]), torch.tensor([[[1.0, 3.0, 2.0]]]), 0.99,
                            torch.tensor([False]))
    assert y.item() == pytest.approx(0.5 + 0.99 * 3.0)


def test_entropy_and_target():
    uniform = torch.zeros(1, 1, 17)
    assert losses.entropy(uniform).item() == pytest.approx(math.log(17), rel=1e-6)
    assert losses.target_entropy(17, 0.3) == pytest.approx(0.3 * math.log(17))


@pytest.mark.parametrize("alpha,expected", [
    (2.0, 1.718 + 2.0), (1.0, 1.718 + 1.0), (0.5, math.exp(0.5)), (0.1, 0.1 * math.exp(0.1)),
    (0.05, 0.1 * math.exp(0.05)), (0.005, 0.01 * math.exp(0.005)), (0.0005, 0.001 * math.exp(0.0005)),
])
def test_temperature_activation_pieces(alpha, expected):
    assert losses.temperature_activation(torch.tensor(alpha)).item() == pytest.approx(expected, rel=1e-6)


def _entropy_after_tuning(start_alpha: float, steps: int = 400) -> tuple[float, float]:
    """Tune α by the temperature loss against fixed Q-values; return (start, end) entropy."""
    q = torch.tensor([[[3.0, 1.0, 0.5, 0.0, -1.0] + [-2.0] * 12]])
    alpha = torch.nn.Parameter(torch.tensor(start_alpha))
    opt = torch.optim.Adam([alpha], lr=0.05)
    target = losses.target_entropy(17, 0.3)
    h0 = losses.entropy(q / alpha.detach()).item()
    for _ in range(steps):
        h = losses.entropy(q / alpha.detach()).mean()
        opt.zero_grad()
        losses.temperature_loss(alpha, h, target).backward()
        opt.step()
        losses.clamp_alpha_(alpha)
    return h0, losses.entropy(q / alpha.detach()).item(), target


@pytest.mark.parametrize("start_alpha", [0.05, 5.0])
def test_temperature_update_moves_entropy_towards_target(start_alpha):
    h0, h1, target = _entropy_after_tuning(start_alpha)
    assert abs(h1 - target) < abs(h0 - target) * 0.5
    assert abs(h1 - target) < 0.15


def test_alpha_stays_positive():
    alpha = torch.nn.Parameter(torch.tensor(-1.0))
    losses.clamp_alpha_(alpha)
    assert alpha.item() == pytest.approx(losses.ALPHA_MIN)


def test_maac_losses_by_hand():
    logits = torch.log(torch.tensor([[[0.25, 0.75]]]))
    q_all = torch.tensor([[[1.0, 3.0]]])
    actions = torch.tensor([[1]])
    logits.requires_grad_(True)
    loss = losses.maac_actor_loss(logits, q_all, actions, alpha=0.1)
    baseline = 0.25 * 1 + 0.75 * 3
    adv = 3.0 - baseline
    logp = math.log(0.75)
    assert loss.item() == pytest.approx(logp * (0.1 * logp - adv), rel=1e-5)
    y = losses.maac_critic_target(torch.tensor([[1.0]]), q_all, logits.detach(), actions, 0.1, 0.5,
                                  torch.tensor([False]))
    assert y.item() == pytest.approx(1 + 0.5 * (3.0 - 0.1 * logp), rel=1e-5)
    assert np.isfinite(loss.item())


# ---------------------------------------------------------------- cases the mutation run found
# (docs/testing.md): each pins a behaviour that a one-token change to losses.py broke unnoticed.

def test_terminal_transitions_do_not_bootstrap():
    r = torch.tensor([[0.5, -1.0]])
    next_q = torch.tensor([[[1.0, 3.0], [2.0, 0.0]]])
    done = torch.tensor([True])
    assert losses.max_q_target(r, next_q, 0.99, done).tolist() == [[0.5, -1.0]]
    assert losses.soft_q_target(r, next_q, 0.5, 0.99, done).tolist() == [[0.5, -1.0]]
    logits = torch.zeros(1, 2, 2)
    y = losses.maac_critic_target(r, next_q, logits, torch.tensor([[1, 0]]), 0.1, 0.99, done)
    assert y.tolist() == [[0.5, -1.0]]


def test_entropy_is_per_agent():
    logits = torch.stack([torch.zeros(17), torch.tensor([50.0] + [0.0] * 16)])[None]   # (1, 2, 17)
    h = losses.entropy(logits)
    assert h.shape == (1, 2)
    assert h[0, 0].item() == pytest.approx(math.log(17), rel=1e-6) and h[0, 1].item() < 1e-6


@pytest.mark.parametrize("alpha,expected", [(0.01, 0.01 * math.exp(0.01)),
                                            (0.001, 0.001 * math.exp(0.001))])
def test_temperature_activation_at_the_boundaries(alpha, expected):
    """At α = 0.01 and 0.001 exactly the lower piece applies (the reference's strict >)."""
    assert losses.temperature_activation(torch.tensor(alpha)).item() == pytest.approx(expected, rel=1e-6)


def test_maac_baseline_is_per_agent():
    """Two agents with different Q: each one's baseline is its own Σ_a π(a)·Q(a)."""
    logits = torch.log(torch.tensor([[[0.25, 0.75], [0.5, 0.5]]]))
    q_all = torch.tensor([[[1.0, 3.0], [10.0, 0.0]]])
    actions = torch.tensor([[1, 0]])
    loss = losses.maac_actor_loss(logits, q_all, actions, alpha=0.1)
    terms = [(math.log(0.75), 3.0 - 2.5), (math.log(0.5), 10.0 - 5.0)]
    expected = sum(lp * (0.1 * lp - adv) for lp, adv in terms) / 2
    assert loss.item() == pytest.approx(expected, rel=1e-5)
