"""The weights store (DESIGN §4.1): :class:`WeightsStore` holds the latest published weights as an
ObjectRef (the learner makes one ``ray.put`` per version and hands the ref over inside a list, so
Ray does not resolve it), with its version and α; :func:`fetch_weights` is how rollout actors, the
evaluator and the gRPC API read it."""

from __future__ import annotations

import ray


@ray.remote(num_cpus=0.01, max_restarts=-1)
class WeightsStore:
    def __init__(self):
        self.version = -1
        self.alpha = None
        self.ref = None

    def set(self, ref_list: list, version: int, alpha: float) -> None:
        self.ref, self.version, self.alpha = ref_list[0], int(version), float(alpha)

    def latest(self, known_version: int = -2) -> tuple[int, float, list] | None:
        """(version, alpha, [ref]) when the version differs from ``known_version``, else None."""
        if self.ref is None or self.version == known_version:
            return None
        return self.version, self.alpha, [self.ref]

    def get_version(self) -> int:
        return self.version


def fetch_weights(store, known_version: int, timeout: float = 30.0):
    """(version, alpha, weights) from the store, or None when unchanged, nothing published yet or
    the store cannot answer now."""
    try:
        found = ray.get(store.latest.remote(known_version), timeout=timeout)
        if found is None:
            return None
        version, alpha, (ref,) = found
        return version, alpha, ray.get(ref, timeout=timeout)
    except (ray.exceptions.RayActorError, ray.exceptions.ObjectLostError,
            ray.exceptions.GetTimeoutError):
        # the store is restarting, or the learner that owned the weights died: keep acting with
        # the weights held, ask again next batch
        return None


__all__ = ["WeightsStore", "fetch_weights"]
