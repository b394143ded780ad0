"""sagmcs: the SAG-MCS multi-UAV crowdsensing simulator and ms-SDRGN training.

    import sagmcs
    env = sagmcs.make_env("paper", num_envs=8, seed=0)
    obs, info = env.reset()
"""

from sagmcs.config import Config, ConfigError, load_config, preset
from sagmcs.env import NUM_ACTIONS, SagMcsEnv, global_view, make_env

__version__ = "0.1.0"


def parallel_env(preset_or_config="paper", seed=None, render_mode=None):
    """A PettingZoo ParallelEnv over one SAG-MCS env (agents ``uav_0`` … ``uav_{U-1}``)."""
    from sagmcs.env.pettingzoo_env import SagMcsParallelEnv
    return SagMcsParallelEnv(preset_or_config, seed=seed, render_mode=render_mode)


__all__ = ["Config", "ConfigError", "load_config", "preset", "make_env", "parallel_env",
           "global_view", "SagMcsEnv", "NUM_ACTIONS", "__version__"]
