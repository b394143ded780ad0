"""Coverage, fairness, energy and CFE (eq. 3, 4, 7, 8), batched over envs."""

from __future__ import annotations

import numpy as np

METRIC_NAMES = ("reward", "cfe", "coverage", "fairness", "energy")
#: Behaviour diagnostics per episode: share of UAV-steps begun with an empty battery, arrivals at a
#: station and collisions per UAV-episode, and the mean per UAV-step of each reward term.
DIAGNOSTIC_NAMES = ("drained_share", "station_visits", "collisions", "r_self", "r_swarm",
                    "r_charge", "r_energy", "shaping")
_TERMS = ("r_self", "r_swarm", "r_charge", "r_energy", "shaping")


def coverage_index(w: np.ndarray, data: np.ndarray, t: int) -> np.ndarray:
    """c_t = Σ_k w_t(k)·d(k) / (K·t); w and data are (E, K)."""
    return (w * data).sum(-1) / (w.shape[-1] * t)


def fairness_index(w: np.ndarray, data: np.ndarray) -> np.ndarray:
    """f_t = (Σ w·d)² / (K·Σ (w·d)²), 0 when nothing was covered."""
    wd = w * data
    num = wd.sum(-1) ** 2
    den = w.shape[-1] * (wd * wd).sum(-1)
    return np.divide(num, den, out=np.zeros_like(num, dtype=np.float64), where=den > 0)


def cfe_index(coverage: np.ndarray, fairness: np.ndarray, energy: np.ndarray) -> np.ndarray:
    return coverage * fairness / energy


def episode_metrics(w: np.ndarray, data: np.ndarray, t: int, energy_sum: np.ndarray,
                    num_uavs: int, reward_sum: np.ndarray) -> dict[str, np.ndarray]:
    """All five metrics, (E,) arrays, from the counters after t steps."""
    c = coverage_index(w, data, t)
    f = fairness_index(w, data)
    e = energy_sum / (t * num_uavs)
    return {"reward": reward_sum.astype(np.float64), "cfe": cfe_index(c, f, e), "coverage": c,
            "fairness": f, "energy": e}


class MetricTracker:
    """Running counters of one batched episode: w_t(k), Σ e, Σ r and the diagnostics' sums."""

    def __init__(self, poi_data: np.ndarray, num_uavs: int):
        self.data = poi_data
        self.num_uavs = num_uavs
        E = poi_data.shape[0]
        self.w = np.zeros(poi_data.shape, dtype=np.int64)
        self.energy_sum = np.zeros(E)
        self.reward_sum = np.zeros(E)
        self.sums = {name: np.zeros(E) for name in DIAGNOSTIC_NAMES}
        self._was_charging = np.zeros((E, num_uavs), dtype=bool)
        self.t = 0

    def update(self, covered: np.ndarray, energy: np.ndarray, reward: np.ndarray, terms=None,
               drained: np.ndarray | None = None, collision: np.ndarray | None = None,
               charging: np.ndarray | None = None) -> None:
        """One step's counters; ``terms`` (a RewardTerms), ``drained`` (UAVs that began the step
        empty), ``collision`` and ``charging`` (E, U) feed the diagnostics when given."""
        self.w += covered
        self.energy_sum += energy.sum(-1)
        self.reward_sum += reward.sum(-1)
        if drained is not None:
            self.sums["drained_share"] += drained.sum(-1)
        if collision is not None:
            self.sums["collisions"] += collision.sum(-1)
        if charging is not None:
            self.sums["station_visits"] += (charging & ~self._was_charging).sum(-1)
            self._was_charging = charging.copy()
        if terms is not None:
            for name in _TERMS:
                value = getattr(terms, name)
                if value is not None:
                    self.sums[name] += value.sum(-1)
        self.t += 1

    def result(self) -> dict[str, np.ndarray]:
        out = episode_metrics(self.w, self.data, self.t, self.energy_sum, self.num_uavs,
                              self.reward_sum)
        per_uav_step = max(self.t, 1) * self.num_uavs
        for name in DIAGNOSTIC_NAMES:
            scale = self.num_uavs if name in ("station_visits", "collisions") else per_uav_step
            out[name] = self.sums[name] / scale
        return out


def summarize(values: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Mean and std over episodes of each metric and of each diagnostic present:
    {name: {"mean": …, "std": …}}."""
    names = METRIC_NAMES + tuple(n for n in DIAGNOSTIC_NAMES if n in values)
    return {k: {"mean": float(np.mean(values[k])), "std": float(np.std(values[k]))}
            for k in names}
