"""The weights store (DESIGN §4.1): :class:`WeightsStore` holds the latest published weights as
ObjectRefs (the learner makes one ``ray.put`` per version and hands the refs over inside a list,
so Ray does not resolve them), with their version and α; :func:`fetch_weights` is how rollout
actors, the evaluator and the gRPC API read them. The list holds the acting weights
(:data:`ACTING`) and, where the learner averages its policy (``learning.policy_average``), the
averaged weights that evaluations score (:data:`EVALUATION`)."""

from __future__ import annotations

import ray

#: Which published weights to fetch: the acting network's, or those evaluations score (the same
#: ones unless the policy is averaged).
ACTING, EVALUATION = 0, 1


@ray.remote(num_cpus=0.01, max_restarts=-1)
class WeightsStore:
    def __init__(self):
        self.version = -1
        self.alpha = None
        self.refs: list = []

    def set(self, ref_list: list, version: int, alpha: float) -> None:
        self.refs, self.version, self.alpha = list(ref_list), int(version), float(alpha)

    def latest(self, known_version: int = -2, which: int = ACTING) -> tuple[int, float, list] | None:
        """(version, alpha, [ref]) of the ``which`` weights (the acting ones where only those were
        published) when the version differs from ``known_version``, else None."""
        if not self.refs or self.version == known_version:
            return None
        return self.version, self.alpha, [self.refs[min(which, len(self.refs) - 1)]]

    def get_version(self) -> int:
        return self.version


def fetch_weights(store, known_version: int, timeout: float = 30.0, which: int = ACTING):
    """(version, alpha, weights) from the store (``which``: :data:`ACTING` or :data:`EVALUATION`),
    or None when unchanged, nothing published yet or the store cannot answer now."""
    try:
        found = ray.get(store.latest.remote(known_version, which), timeout=timeout)
        if found is None:
            return None
        version, alpha, (ref,) = found
        return version, alpha, ray.get(ref, timeout=timeout)
    except (ray.exceptions.RayActorError, ray.exceptions.ObjectLostError,
            ray.exceptions.GetTimeoutError):
        # the store is restarting, or the learner that owned the weights died: keep acting with
        # the weights held, ask again next batch
        return None


__all__ = ["ACTING", "EVALUATION", "WeightsStore", "fetch_weights"]
