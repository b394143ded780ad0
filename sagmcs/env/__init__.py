"""The SAG-MCS environment: batched core, PettingZoo adapter, reference policies, rendering."""

from sagmcs.env.batched import SagMcsEnv, make_env, resolve_config
from sagmcs.env.observe import State, global_view, observe
from sagmcs.env.physics import NUM_ACTIONS
from sagmcs.env.world import World

__all__ = ["SagMcsEnv", "make_env", "resolve_config", "State", "World", "global_view", "observe",
           "NUM_ACTIONS"]
