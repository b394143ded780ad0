"""Validation of a whole Config: every problem is one ConfigError line naming the field."""

from __future__ import annotations

import math
from typing import Any

from sagmcs.config.schema import Config, ConfigError


def _check(ok: bool, path: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"{path}: {message}")


def _positive_int(section: Any, prefix: str, name: str, minimum: int = 1) -> None:
    value = getattr(section, name)
    _check(value >= minimum, f"{prefix}.{name}", f"must be an integer >= {minimum}, got {value}")


def _positive(section: Any, prefix: str, name: str, strict: bool = True) -> None:
    value = getattr(section, name)
    ok = math.isfinite(value) and (value > 0 if strict else value >= 0)
    _check(ok, f"{prefix}.{name}", f"must be {'> 0' if strict else '>= 0'}, got {value}")


def _fraction(section: Any, prefix: str, name: str) -> None:
    value = getattr(section, name)
    _check(0.0 <= value <= 1.0, f"{prefix}.{name}", f"must be a probability in [0, 1], got {value}")


def _range(section: Any, prefix: str, name: str) -> None:
    lo, hi = getattr(section, name)
    _check(0 < lo <= hi, f"{prefix}.{name}", f"must be a range 0 < low <= high, got [{lo}, {hi}]")


def validate(cfg: Config) -> None:
    """Raise ConfigError naming the first invalid field."""
    env = cfg.env
    for name in ("num_uavs", "num_pois", "num_stations", "num_clusters", "base_map_size",
                 "satellite_size", "satellite_period", "episode_length"):
        _positive_int(env, "env", name)
    for name in ("num_disc_obstacles", "num_rect_obstacles"):
        _positive_int(env, "env", name, minimum=0)
    for name in ("scale", "coverage_radius", "observation_radius", "comm_radius", "charge_radius",
                 "battery_capacity", "a_max", "v_max", "cluster_sigma", "station_sigma"):
        _positive(env, "env", name)
    _positive(env, "env", "cluster_min_separation", strict=False)
    _fraction(env, "env", "comm_dropout")
    _check(0.0 <= env.drag < 1.0, "env.drag", f"must be in [0, 1), got {env.drag}")
    for name in ("disc_radius_range", "rect_side_range", "poi_data_range"):
        _range(env, "env", name)
    _check(env.map_size >= 8, "env.scale", f"gives a map of {env.map_size} cells; need >= 8 "
           f"(scale >= {8 / env.base_map_size:.3f})")
    _check(env.r_obs >= 1, "env.observation_radius",
           f"scaled radius rounds to {env.r_obs}; need >= 1")
    _check(env.r_cov <= env.r_obs, "env.coverage_radius",
           f"R_cov ({env.r_cov:g} cells) must not exceed R_obs ({env.r_obs} cells); allowed "
           f"range at scale {env.scale:g}: (0, {env.r_obs / env.scale:g}]")
    _check(env.satellite_size <= env.map_size, "env.satellite_size",
           f"must be <= the map size {env.map_size}, got {env.satellite_size}")
    start_cells = int(0.8 * env.map_size) ** 2
    _check(env.num_uavs <= start_cells, "env.num_uavs",
           f"{env.num_uavs} UAVs need distinct free start cells but the start region has at most "
           f"{start_cells}")
    _check(env.cluster_min_separation * math.sqrt(max(env.num_clusters - 1, 0)) <= 0.7 * 1.5,
           "env.cluster_min_separation",
           f"{env.cluster_min_separation} is too large for {env.num_clusters} clusters in "
           "[0.15L, 0.85L]^2")

    for name in ("eta_self", "eta_swarm", "charge_bonus", "collision_penalty", "drained_penalty"):
        _positive(cfg.reward, "reward", name, strict=False)
    rw = cfg.reward
    _check(rw.energy_factor in ("all", "positive"), "reward.energy_factor",
           f"must be all or positive, got {rw.energy_factor!r}")
    for name in ("battery_potential", "station_potential"):
        _positive(rw, "reward", name, strict=False)
    _check(0.0 < rw.need_threshold <= 1.0, "reward.need_threshold",
           f"must be in (0, 1], got {rw.need_threshold}")
    _fraction(rw, "reward", "shaping_discount")
    if rw.battery_potential > 0 or rw.station_potential > 0:
        _check(rw.shaping_discount == cfg.learning.gamma, "reward.shaping_discount",
               f"must equal learning.gamma ({cfg.learning.gamma}) when shaping is on, got "
               f"{rw.shaping_discount}")

    for name in ("drag_coefficient", "front_area", "air_density", "weight", "width",
                 "hover_speed", "hover_extra"):
        _positive(env.energy, "env.energy", name)
    _positive(env.energy, "env.energy", "e0", strict=False)

    m = cfg.model
    kinds = ("ms_sdrgn", "dqn", "dgn", "maac")
    _check(m.kind in kinds, "model.kind", f"must be one of {', '.join(kinds)}, got {m.kind!r}")
    for name in ("hidden", "heads", "head_dim", "local_second_channels"):
        _positive_int(m, "model", name)
    _check(m.gat_layers in (0, 1, 2), "model.gat_layers", f"must be 0, 1 or 2, got {m.gat_layers}")
    _check(m.local_first_stride in (1, 2), "model.local_first_stride",
           f"must be 1 or 2, got {m.local_first_stride}")

    ln = cfg.learning
    _check(0.0 <= ln.gamma <= 1.0, "learning.gamma", f"must be in [0, 1], got {ln.gamma}")
    for name in ("lr", "alpha_lr", "alpha_init", "reward_scale"):
        _positive(ln, "learning", name)
    _positive(ln, "learning", "checkpoint_interval_s", strict=False)
    for name in ("batch_size", "target_update_interval", "episodes", "n_step"):
        _positive_int(ln, "learning", name)
    _check(ln.precision in ("fp32", "bf16", "auto"), "learning.precision",
           f"must be fp32, bf16 or auto, got {ln.precision!r}")
    _check(ln.device in ("auto", "cpu", "cuda"), "learning.device",
           f"must be auto, cpu or cuda, got {ln.device!r}")
    for name in ("target_entropy_fraction", "epsilon_start", "epsilon_end", "epsilon_soft_floor",
                 "epsilon_decay_fraction", "explore_to_station_below", "demo_margin_below",
                 "lr_final_fraction", "lr_drop_at"):
        _fraction(ln, "learning", name)
    _check(0.0 < ln.lr_drop_factor <= 1.0, "learning.lr_drop_factor",
           f"must be in (0, 1], got {ln.lr_drop_factor}")
    _check(0.0 <= ln.policy_average < 1.0, "learning.policy_average",
           f"must be in [0, 1) (0 = no average), got {ln.policy_average}")
    _check(0.0 <= ln.demo_fraction < 1.0, "learning.demo_fraction",
           f"must be in [0, 1), got {ln.demo_fraction}")
    _positive(ln, "learning", "demo_margin", strict=False)
    _check(ln.demo_margin == 0 or m.kind != "maac", "learning.demo_margin",
           "applies to the Q-learners (ms_sdrgn, dqn, dgn), not maac; set it to 0")

    rp = cfg.replay
    _positive_int(rp, "replay", "capacity")
    _positive_int(rp, "replay", "min_size", minimum=0)
    _check(rp.min_size <= rp.capacity, "replay.min_size",
           f"must be <= replay.capacity ({rp.capacity}), got {rp.min_size}")
    _positive(rp, "replay", "samples_per_insert")
    _positive_int(rp, "replay", "max_bytes")

    sv = cfg.services
    for name in ("num_actors", "envs_per_actor", "num_shards", "sample_batches", "num_learners"):
        _positive_int(sv, "services", name)
    _check(cfg.learning.batch_size % sv.num_learners == 0, "services.num_learners",
           f"learning.batch_size {cfg.learning.batch_size} must split evenly over "
           f"{sv.num_learners} learners")
    _check(sv.num_learners == 1 or cfg.model.kind != "maac", "services.num_learners",
           "a learner group trains the Q learners (ms_sdrgn, dgn, dqn), not maac")
    _positive_int(sv, "services", "learner_threads", minimum=0)
    for name in ("metrics_port", "grpc_port"):
        port = getattr(sv, name)
        _check(0 <= port <= 65535, f"services.{name}", f"must be a port in [0, 65535], got {port}")

    _positive_int(cfg.eval, "eval", "episodes")
    _positive_int(cfg.eval, "eval", "interval_updates")
    _check(0 <= cfg.eval.seed < 2**32 - 1024, "eval.seed",
           f"must be in [0, 2**32 - 1024) (training worlds use seeds >= 2**32), got {cfg.eval.seed}")
