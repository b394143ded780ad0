"""Policy networks (DESIGN §2): ms-SDRGN with its ablations, and the DQN, DGN and MAAC baselines.

    model = build_model(cfg.model, cfg.env)
    inp = obs_to_torch(obs, info["adjacency"])
    q, hidden = model(inp, hidden)            # (E, U, 17), (E, U, H) or None

Model input: local (B, U, 3, S, S) float32, satellite (B, 3, Ls, Ls) float32, satellite_cell
(B, U, 2) int64, self (B, U, D) float32, adjacency (B, U, U) bool with self loops.

``kind`` fixes a baseline's structure (DQN: fused MLP encoder, no attention, no memory; DGN: the
same encoder + two attention layers, no memory; MAAC: actor + attention critic); ``hidden``,
``heads``, ``head_dim`` and ``shared_satellite`` apply to every kind, the ablation switches only
to ms_sdrgn (``soft`` only to learning).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from sagmcs.config import EnvConfig, ModelConfig
from sagmcs.models.blocks import GraphAttention, agent_views, masked_attention
from sagmcs.models.graph_q import GraphQNetwork
from sagmcs.models.maac import MAAC

#: Table 3 ablations of ms-SDRGN as ModelConfig overrides. "-ms" replaces the local CNN by an MLP
#: on the flattened window (the global CNN stays, as in the paper and DESIGN §2.1).
ABLATIONS: dict[str, dict[str, object]] = {
    "-ms": {"multiscale": False},
    "-1GAT": {"gat_layers": 1},
    "-2GAT": {"gat_layers": 0},
    "-GRU": {"recurrent": False},
    "-Soft": {"soft": False},
}

_INPUT_DTYPES = {"local": torch.float32, "satellite": torch.float32,
                 "satellite_cell": torch.int64, "self": torch.float32}


def build_model(model_cfg: ModelConfig, env_cfg: EnvConfig) -> nn.Module:
    """The network for ``model_cfg.kind``, sized for ``env_cfg``."""
    widths = dict(hidden=model_cfg.hidden, heads=model_cfg.heads, head_dim=model_cfg.head_dim,
                  shared_satellite=model_cfg.shared_satellite,
                  battery_gated_self=model_cfg.battery_gated_self,
                  station_features=model_cfg.station_features)
    kind = model_cfg.kind
    if kind == "ms_sdrgn":
        return GraphQNetwork(env_cfg, gat_layers=model_cfg.gat_layers,
                             recurrent=model_cfg.recurrent, local_cnn=model_cfg.multiscale,
                             local_first_stride=model_cfg.local_first_stride,
                             local_second_channels=model_cfg.local_second_channels, **widths)
    if kind in ("dqn", "dgn"):
        return GraphQNetwork(env_cfg, gat_layers=2 if kind == "dgn" else 0, recurrent=False,
                             local_cnn=False, global_cnn=False, fuse_encoder=True, **widths)
    if kind == "maac":
        return MAAC(env_cfg, **widths)
    raise ValueError(f"model.kind: unknown kind {kind!r}; choose ms_sdrgn, dqn, dgn or maac")


def recurrent_size(model_cfg: ModelConfig) -> int:
    """Width of the recurrent state the network of ``model_cfg`` carries between steps (0: none),
    what a replay stores per UAV-step: read from the config, no network built."""
    return int(model_cfg.hidden) if model_cfg.kind == "ms_sdrgn" and model_cfg.recurrent else 0


def obs_to_torch(obs: dict[str, np.ndarray], adjacency: np.ndarray,
                 device: str | torch.device = "cpu") -> dict[str, Tensor]:
    """The env's batched observation (E, U, …) and adjacency (E, U, U) as model input tensors."""
    inp = {key: torch.as_tensor(np.asarray(obs[key]), dtype=dtype, device=device)
           for key, dtype in _INPUT_DTYPES.items()}
    inp["adjacency"] = torch.as_tensor(np.asarray(adjacency), device=device).bool()
    return inp


__all__ = ["ABLATIONS", "build_model", "recurrent_size", "obs_to_torch", "GraphQNetwork", "MAAC", "GraphAttention",
           "agent_views", "masked_attention"]
