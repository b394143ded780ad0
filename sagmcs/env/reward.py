"""Coverage and the heuristic reward (DESIGN §1.6), batched over (E, U)."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from sagmcs.config import RewardConfig


@numba.njit(cache=True, nogil=True)
def _coverage_kernel(uav_xy, active, poi_xy, r2, out):
    E, U, K = out.shape
    for e in range(E):
        for u in range(U):
            if not active[e, u]:
                out[e, u, :] = False
                continue
            x, y = uav_xy[e, u, 0], uav_xy[e, u, 1]
            for k in range(K):
                dx = x - poi_xy[e, k, 0]
                dy = y - poi_xy[e, k, 1]
                out[e, u, k] = dx * dx + dy * dy <= r2


def coverage(uav_xy: np.ndarray, active: np.ndarray, poi_xy: np.ndarray,
             radius: float) -> np.ndarray:
    """(E, U, K) bool: PoI k within R_cov of UAV u (distance <= R_cov), empty for UAVs with a
    drained battery."""
    E, U = active.shape
    out = np.empty((E, U, poi_xy.shape[1]), dtype=bool)
    _coverage_kernel(np.ascontiguousarray(uav_xy, dtype=np.float64), np.ascontiguousarray(active),
                     np.ascontiguousarray(poi_xy, dtype=np.float64), float(radius) ** 2, out)
    return out


def nearest_station(uav_xy: np.ndarray, station_xy: np.ndarray) -> np.ndarray:
    """(E, U) distance to the nearest charging station."""
    dx = uav_xy[:, :, None, 0] - station_xy[:, None, :, 0]
    dy = uav_xy[:, :, None, 1] - station_xy[:, None, :, 1]
    return np.sqrt((dx * dx + dy * dy).min(-1))


@dataclass(frozen=True)
class RewardTerms:
    """Every term per UAV, (E, U) each, so tests and diagnostics can read them."""

    r_self: np.ndarray
    r_swarm: np.ndarray
    r_charge: np.ndarray
    r_energy: np.ndarray
    total: np.ndarray
    """The task reward of eq. 18–22: what metrics and the episodic reward count."""
    shaping: np.ndarray | None = None
    """F = γ·Φ(s') − Φ(s), added to ``total`` for learning only (zeros when shaping is off)."""

    @property
    def learning(self) -> np.ndarray:
        """The reward the learner sees: task reward plus shaping."""
        return self.total if self.shaping is None else self.total + self.shaping


def reward(cfg: RewardConfig, cov: np.ndarray, poi_data: np.ndarray, links: np.ndarray,
           station_dist: np.ndarray, map_size: int, charging: np.ndarray, energy: np.ndarray,
           battery_after: np.ndarray, active: np.ndarray, collision: np.ndarray) -> RewardTerms:
    """The reward of eq. 18–22 with DESIGN's fixes.

    cov (E, U, K) from :func:`coverage`; links (E, U, U) adjacency; energy e (E, U) of this step;
    battery_after ε = φ after this step's consumption; active = φ > 0 when the step began."""
    cov_f = cov.astype(np.float64)                                       # 0/1
    covered_by = cov_f.sum(1)                                            # (E, K) UAVs per PoI
    per_poi = np.stack([poi_data * (covered_by == 1), np.ones_like(poi_data)], -1)
    sums = np.matmul(cov_f, per_poi)              # (E, U, 2): data covered alone, PoIs covered
    r_self = np.where(sums[..., 1] > 0, cfg.eta_self * sums[..., 0], cfg.no_cover_penalty)

    U = links.shape[1]
    others = links & ~np.eye(U, dtype=bool)
    n_nb = others.sum(-1)
    nb_cov = np.matmul(others.astype(np.float32), cov_f.astype(np.float32)) > 0   # (E, U, K)
    swarm_data = np.matmul(nb_cov.astype(np.float64), poi_data[:, :, None])[..., 0]
    r_swarm = np.where(n_nb > 0, cfg.eta_swarm * swarm_data / np.maximum(n_nb, 1), 0.0)

    r_charge = -station_dist / (np.sqrt(2.0) * map_size) + cfg.charge_bonus * charging
    r_energy = 1.0 / energy
    penalty = cfg.collision_penalty * collision
    eps = battery_after
    mixed = (r_self + r_swarm) * eps + r_charge * (1.0 - eps)
    if cfg.energy_factor == "positive":
        mixed = np.where(mixed > 0, mixed * r_energy, mixed)
    else:
        mixed = mixed * r_energy
    live = mixed - penalty
    drained = r_charge - cfg.drained_penalty - penalty
    return RewardTerms(r_self=r_self, r_swarm=r_swarm, r_charge=r_charge, r_energy=r_energy,
                       total=np.where(active, live, drained))


def shaping_potential(cfg: RewardConfig, battery: np.ndarray, station_dist: np.ndarray,
                      map_size: int) -> np.ndarray:
    """Φ(s) per UAV (E, U): −w_b·(1 − φ) − w_s·need(φ)·θ (0 when both weights are 0).

    Φ is 0 with a full battery, so reaching a station (φ → 1) pays F = −Φ(s) at once: the
    discounted value of recharging becomes an immediate, battery-proportional signal, and
    the shaping term F = γ·Φ(s') − Φ(s) leaves the optimal policy unchanged."""
    theta = station_dist / (np.sqrt(2.0) * map_size)
    need = np.clip(1.0 - battery / cfg.need_threshold, 0.0, 1.0)
    return -cfg.battery_potential * (1.0 - battery) - cfg.station_potential * need * theta


def shaping_enabled(cfg: RewardConfig) -> bool:
    return cfg.battery_potential > 0 or cfg.station_potential > 0
