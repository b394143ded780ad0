"""The replay ratio (DESIGN §4.1): Reverb's ``SampleToInsertRatio``, counted in transitions
(env steps). Pure bookkeeping, no waiting: the serial trainer asks it how many updates are due
after each inserted batch, a Ray replay shard waits on it.

- sampling waits until the replay holds ``min_size`` steps (and at least the batch);
- with ``credit = (inserted - min_size) * samples_per_insert + error_buffer - sampled``,
  a sample of ``n`` transitions waits while ``credit < n`` (inserts lag), and an insert waits while
  ``credit > 2 * error_buffer`` (samples lag).

``replay.samples_per_insert`` is the one replay-ratio knob of both training modes.
"""

from __future__ import annotations


class RateLimiter:
    """Samples-per-insert bookkeeping over ``inserted`` steps and ``sampled`` transitions."""

    def __init__(self, min_size: int, samples_per_insert: float, error_buffer: float):
        if not samples_per_insert > 0:
            raise ValueError(f"samples_per_insert: expected a number > 0, got {samples_per_insert}")
        self.min_size = int(min_size)
        self.spi = float(samples_per_insert)
        self.error_buffer = float(error_buffer)
        self.inserted = 0
        self.sampled = 0

    def credit(self) -> float:
        return (self.inserted - self.min_size) * self.spi + self.error_buffer - self.sampled

    def can_insert(self) -> bool:
        return self.inserted < self.min_size or self.credit() <= 2 * self.error_buffer

    def can_sample(self, size: int, n: int) -> bool:
        return size >= max(self.min_size, n) and self.credit() >= n

    def samples_due(self, size: int, n: int) -> int:
        """How many samples of ``n`` transitions the ratio allows now, from a replay of ``size``
        steps (what a serial trainer runs after an insert)."""
        if size < max(self.min_size, n):
            return 0
        return max(0, int((self.credit() + 1e-9) // n))

    def state_dict(self) -> dict[str, int]:
        return {"inserted": self.inserted, "sampled": self.sampled}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.inserted, self.sampled = int(state["inserted"]), int(state["sampled"])


__all__ = ["RateLimiter"]
