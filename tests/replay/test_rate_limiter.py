"""The replay ratio's bookkeeping (sagmcs.replay.RateLimiter), shared by the serial trainer and
the Ray replay shards."""

import pytest

from sagmcs.replay import RateLimiter


def test_rate_limiter_bookkeeping():
    lim = RateLimiter(min_size=20, samples_per_insert=2.0, error_buffer=10.0)
    assert lim.can_insert() and not lim.can_sample(size=0, n=1)
    lim.inserted = 20
    assert lim.can_sample(20, 10) and not lim.can_sample(20, 11)   # credit = error buffer
    lim.inserted = 25                                              # credit 20: still inserts
    assert lim.can_insert() and lim.can_sample(25, 20)
    lim.inserted = 26                                              # credit 22 > 2·buffer
    assert not lim.can_insert()
    with pytest.raises(ValueError, match="samples_per_insert"):
        RateLimiter(1, 0.0, 1.0)


def test_samples_due_is_what_can_sample_allows_in_a_row():
    lim = RateLimiter(min_size=20, samples_per_insert=1.5, error_buffer=8.0)
    lim.inserted = 10
    assert lim.samples_due(size=10, n=8) == 0             # below min_size: nothing yet
    lim.inserted = 60                                     # credit (60 − 20)·1.5 + 8 = 68
    assert lim.samples_due(size=60, n=8) == 8
    for _ in range(8):
        assert lim.can_sample(60, 8)
        lim.sampled += 8
    assert not lim.can_sample(60, 8) and lim.samples_due(60, 8) == 0
    assert lim.samples_due(size=4, n=8) == 0              # a replay smaller than the batch


def test_state_round_trips():
    lim = RateLimiter(20, 2.0, 4.0)
    lim.inserted, lim.sampled = 123, 45
    other = RateLimiter(20, 2.0, 4.0)
    other.load_state_dict(lim.state_dict())
    assert (other.inserted, other.sampled, other.credit()) == (123, 45, lim.credit())
    with pytest.raises(ValueError, match="samples_per_insert"):
        RateLimiter(1, float("nan"), 1.0)


def test_limits_at_their_boundaries():
    """A fresh limiter has inserted nothing; a ratio below 1 is valid; inserts are free until
    min_size is reached exactly (then the credit rule applies); samples are due from a replay of
    exactly max(min_size, n) steps, counted in whole samples, a credit of exactly n included."""
    lim = RateLimiter(min_size=20, samples_per_insert=0.5, error_buffer=4.0)
    assert lim.inserted == 0 and lim.sampled == 0 and lim.credit() == -6.0
    lim.inserted, lim.sampled = 20, -5       # credit 9 > 2·4 at exactly min_size: must wait
    assert not lim.can_insert()
    lim.inserted, lim.sampled = 19, -5
    assert lim.can_insert()                  # still filling
    lim.inserted, lim.sampled = 28, 0        # credit (28 − 20)·0.5 + 4 = 8
    assert lim.samples_due(size=28, n=8) == 1 and lim.samples_due(size=28, n=3) == 2
    assert lim.samples_due(size=20, n=4) == 2 and lim.samples_due(size=19, n=4) == 0
    lim.sampled = 0.1                        # credit 7.9: not a whole sample of 8
    assert lim.samples_due(size=28, n=8) == 0
