"""One config tree of frozen dataclasses, validated once at the boundary.

    cfg = load_config("small", overrides=["env.num_uavs=6", "env.comm_dropout=0.2"])
    env = make_env(cfg.env, num_envs=8)          # each component gets only its subtree

Distances (radii, speeds, obstacle sizes) are given at scale 1 and multiplied by
``env.scale`` (DESIGN §1.1); the ``EnvConfig`` properties return the scaled values.
Every problem is raised as :class:`ConfigError` with one line that names the field.
"""

from sagmcs.config.loading import config_from_dict, config_hash, load_config, with_episodes
from sagmcs.config.presets import PRESETS, preset
from sagmcs.config.schema import (Config, ConfigError, EnergyConfig, EnvConfig, EvalConfig,
                                  LearningConfig, ModelConfig, ReplayConfig, RewardConfig,
                                  ServicesConfig)
from sagmcs.config.validation import validate

__all__ = ["Config", "ConfigError", "EnvConfig", "RewardConfig", "EnergyConfig", "ModelConfig",
           "LearningConfig", "ReplayConfig", "ServicesConfig", "EvalConfig", "PRESETS", "preset",
           "load_config", "config_from_dict", "validate", "config_hash", "with_episodes"]
