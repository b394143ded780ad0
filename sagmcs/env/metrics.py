"""Coverage, fairness, energy and CFE (eq. 3, 4, 7, 8), batched over envs."""

from __future__ import annotations

import numpy as np

METRIC_NAMES = ("reward", "cfe", "coverage", "fairness", "energy")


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
    """Running counters of one batched episode: w_t(k), Σ e, Σ r."""

    def __init__(self, poi_data: np.ndarray, num_uavs: int):
        self.data = poi_data
        self.num_uavs = num_uavs
        self.w = np.zeros(poi_data.shape, dtype=np.int64)
        self.energy_sum = np.zeros(poi_data.shape[0])
        self.reward_sum = np.zeros(poi_data.shape[0])
        self.t = 0

    def update(self, covered: np.ndarray, energy: np.ndarray, reward: np.ndarray) -> None:
        self.w += covered
        self.energy_sum += energy.sum(-1)
        self.reward_sum += reward.sum(-1)
        self.t += 1

    def result(self) -> dict[str, np.ndarray]:
        return episode_metrics(self.w, self.data, self.t, self.energy_sum, self.num_uavs,
                               self.reward_sum)


def summarize(values: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Mean and std over episodes of each metric: {name: {"mean": …, "std": …}}."""
    return {k: {"mean": float(np.mean(values[k])), "std": float(np.std(values[k]))}
            for k in METRIC_NAMES}
