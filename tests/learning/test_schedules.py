"""Exploration schedules and samplers."""

import numpy as np
import pytest

from sagmcs.learning import schedules


def test_soft_epsilon_decays_from_start_to_zero():
    values = [schedules.epsilon_soft(p, 0.9) for p in np.linspace(0, 1, 11)]
    assert values[0] == pytest.approx(0.9) and values[-1] == pytest.approx(0.0, abs=1e-12)
    assert all(a > b for a, b in zip(values, values[1:]))
    # exponential: the first tenth of training removes more than the last tenth
    assert values[0] - values[1] > 10 * (values[-2] - values[-1])


def test_soft_epsilon_decays_to_its_floor():
    values = [schedules.epsilon_soft(p, 0.9, 0.05) for p in np.linspace(0, 1, 11)]
    assert values[0] == pytest.approx(0.9) and values[-1] == pytest.approx(0.05)
    assert all(a > b > 0.05 for a, b in zip(values[:-2], values[1:-1]))


def test_greedy_epsilon_reaches_end_at_decay_fraction():
    assert schedules.epsilon_greedy(0.0, 0.9, 0.05, 0.6) == pytest.approx(0.9)
    assert schedules.epsilon_greedy(0.6, 0.9, 0.05, 0.6) == pytest.approx(0.05)
    assert schedules.epsilon_greedy(0.9, 0.9, 0.05, 0.6) == pytest.approx(0.05)
    assert 0.05 < schedules.epsilon_greedy(0.3, 0.9, 0.05, 0.6) < 0.9


def test_multinomial_sampler_follows_probabilities():
    rng = np.random.default_rng(0)
    probs = np.tile(np.array([0.7, 0.2, 0.1] + [0.0] * 14), (20000, 1))
    a = schedules.sample_epsilon_multinomial(probs, 0.0, rng)
    freq = np.bincount(a, minlength=17) / len(a)
    assert freq[:3] == pytest.approx([0.7, 0.2, 0.1], abs=0.015) and freq[3:].sum() == 0
    b = schedules.sample_epsilon_multinomial(probs, 1.0, rng)
    assert np.bincount(b, minlength=17).min() > 0  # uniform exploration reaches every action


def test_greedy_sampler():
    rng = np.random.default_rng(0)
    q = np.zeros((1000, 17))
    q[:, 5] = 1
    assert (schedules.sample_epsilon_greedy(q, 0.0, rng) == 5).all()
    frac = (schedules.sample_epsilon_greedy(q, 0.5, rng) != 5).mean()
    assert 0.4 < frac < 0.55  # ε·16/17 of the draws leave the greedy action
