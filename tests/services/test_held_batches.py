"""services.held_batches without a cluster: where each row of a held batch came from, and which
values a held batch gives."""

from __future__ import annotations

import numpy as np
import pytest

from sagmcs.replay import deal_batches
from services.held_batches import HeldBatch, Part, sources_of


@pytest.mark.parametrize("rows, batches", [([32, 32], 8), ([3, 5], 4), ([7], 3), ([5, 1, 6], 4),
                                           ([2, 2], 1)])
def test_the_sources_of_a_batch_are_its_rows_in_order(rows, batches):
    parts = [{"id": np.arange(n) + 100 * p} for p, n in enumerate(rows)]
    by_ref = {f"ref{p}": part for p, part in enumerate(parts)}
    dealt = deal_batches(parts, batches)
    sources = sources_of([Part(f"shard{p}", f"ref{p}", n) for p, n in enumerate(rows)], batches)
    assert len(sources) == batches
    for batch, from_parts in zip(dealt, sources):
        rebuilt = [by_ref[s.ref]["id"][s.start:s.stop] for s in from_parts]
        assert np.array_equal(np.concatenate(rebuilt) if rebuilt else np.zeros(0), batch["id"])
        assert all(s.shard == s.ref.replace("ref", "shard") for s in from_parts)


def test_a_held_batch_without_answers_or_sources_gives_nothing():
    held = HeldBatch({"obs": np.zeros((4, 2))})
    assert not held.coming(0) and not held.ask(0)          # no sources: nothing to ask
    assert held.values(0, wait=0.0) is None and not held.refused
