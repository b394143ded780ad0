"""The presets: paper (exactly DESIGN §3), paper-cpu (the paper's world with learning settings a
CPU trains in hours), small (learns within about an hour on 2 cores) and tiny (for tests)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from sagmcs.config.schema import Config, ConfigError
from sagmcs.config.validation import validate


def _preset_overrides() -> dict[str, dict[str, dict[str, Any]]]:
    return {
        "paper": {},
        "small": {
            # The world is the paper's task at scale 0.5 (every UAV must recharge about twice an
            # episode). The learning values are measured choices (docs/results.md, "small: the
            # charging problem"): the nearest station's direction given to the self encoder (what
            # made charging learnable), γ 0.99, learner-only potential shaping toward stations,
            # ε-actions that fly to a station below 30 % battery, 6.4 samples per inserted step (10
            # updates per episode), target copy every 50 updates, the shared satellite encoder and
            # bf16 where the CPU has it natively (AMX, AVX512-BF16: 3× the updates per hour; fp32
            # elsewhere); 1,600 episodes ≈ 25 minutes on one such core.
            "env": dict(num_uavs=6, num_pois=48, scale=0.5, num_disc_obstacles=8,
                        num_rect_obstacles=12, satellite_size=20, battery_capacity=40.0),
            "reward": dict(battery_potential=20.0, station_potential=200.0, shaping_discount=0.99),
            "model": dict(hidden=128, head_dim=32, shared_satellite=True, station_features=True),
            "learning": dict(batch_size=64, episodes=1600, lr=3e-4, alpha_lr=3e-4, gamma=0.99,
                             reward_scale=0.1, target_update_interval=50,
                             precision="auto", explore_to_station_below=0.3),
            "replay": dict(capacity=20_000, min_size=500, samples_per_insert=6.4),
            "eval": dict(episodes=8, interval_updates=500),
        },
        "paper-cpu": {
            # The paper's own world (env and the reported reward exactly `paper`'s; only the
            # learner-only potential shaping is added) with learning settings that train on a CPU:
            # the shared satellite encoder and batch 64 / width 128 take an update from 540 to
            # 28 GFLOP (docs/results.md, "the paper world"), station features and the ε-flight to a
            # station from `small`, and the learning rate annealed to a tenth over the run against
            # the validation churn of a constant one (../shared/notes: 0.883 → 0.812 at the end);
            # the battery potential 5, not 20: with 20 the late policies charged past what CFE
            # pays for and only one seed's final policy of three beat greedy on CFE, with 5 all
            # three did (docs/results.md, "the paper world"); the action shield in training and
            # 440 episodes, not 640: the reward-optimal policy recharges early (eq. 21 weights
            # coverage by the battery), so validation CFE peaks near episode 350 and falls after;
            # ending there, every seed's final and best policy beat greedy and the best average
            # 0.911 held out (docs/results.md, "trained with the action shield"). The paper's 32
            # channels in the local CNN's second conv, not 16: 16 makes the learner 1.3× faster,
            # but two of its eight seeds stayed hovering near stations and ended below greedy,
            # where the paper's CNN had none of eight (docs/results.md, "A narrower second
            # local conv").
            "reward": dict(battery_potential=5.0, station_potential=200.0, shaping_discount=0.99),
            "model": dict(hidden=128, head_dim=32, shared_satellite=True, station_features=True,
                          action_shield=True),
            "learning": dict(batch_size=64, episodes=440, lr=3e-4, alpha_lr=3e-4, gamma=0.99,
                             lr_final_fraction=0.1, reward_scale=0.1, target_update_interval=50,
                             precision="auto", explore_to_station_below=0.3),
            "replay": dict(capacity=20_000, min_size=500, samples_per_insert=6.4),
            "eval": dict(episodes=16, interval_updates=500),
        },
        "tiny": {
            # A zoomed-out world for tests: radii at scale 1 are enlarged so that at s = 0.3 a UAV
            # sees PoIs beyond its coverage disc (R_obs 9, R_cov 4), and the battery outlasts an
            # episode, so a few minutes of learning on 2 cores give a clear signal.
            "env": dict(num_uavs=4, num_pois=24, scale=0.3, num_disc_obstacles=3,
                        num_rect_obstacles=4, satellite_size=12, episode_length=40,
                        coverage_radius=13.4, observation_radius=30.0, comm_radius=40.0,
                        charge_radius=10.0, battery_capacity=60.0),
            "model": dict(hidden=32, heads=2, head_dim=16),
            "learning": dict(batch_size=32, episodes=160, lr=1e-3, alpha_lr=1e-3, gamma=0.9,
                             reward_scale=0.1),
            "replay": dict(capacity=4_000, min_size=200, samples_per_insert=6.4),
            "services": dict(envs_per_actor=2),
            "eval": dict(episodes=4, interval_updates=50),
        },
    }


PRESETS = tuple(_preset_overrides())


def preset(name: str) -> Config:
    """A complete, validated config for ``paper``, ``paper-cpu``, ``small`` or ``tiny``."""
    table = _preset_overrides()
    if name not in table:
        raise ConfigError(f"preset: unknown preset {name!r}; choose one of {', '.join(table)}")
    cfg = Config(preset=name)
    for section, values in table[name].items():
        cfg = replace(cfg, **{section: replace(getattr(cfg, section), **values)})
    validate(cfg)
    return cfg
