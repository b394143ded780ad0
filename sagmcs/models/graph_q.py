"""The Q-network family: ms-SDRGN, its ablations and the DQN and DGN baselines (DESIGN §2.1).

    e  = ObservationEncoder(inp)                       (B, U, E)
    g1 = GAT(e, A), g2 = GAT(g1, A)                    (B, U, H) each, 0–2 layers
    g  = concat(e, g1, g2)                             skip concatenation
    h' = GRUCell(g, h)  or  ReLU(Linear(g))            (B, U, H)
    Q  = Linear(h')                                    (B, U, 17)

One class; the variants differ only in switches: the encoder (CNN or MLP branches, fused or
not), the number of attention layers and the memory.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sagmcs.config import EnvConfig
from sagmcs.env.physics import NUM_ACTIONS
from sagmcs.models.blocks import (PAPER_LOCAL_SECOND_CHANNELS, GraphAttention,
                                   ObservationEncoder, mlp)


class GraphQNetwork(nn.Module):
    """Parameter-shared Q network over a UAV communication graph.

    ``forward(inp, hidden)`` with inp = {local (B, U, 3, S, S), satellite (B, 3, Ls, Ls),
    satellite_cell (B, U, 2) int64, self (B, U, D), adjacency (B, U, U) bool} and hidden
    (B, U, H) or None (zeros) → (q (B, U, 17) float32, new hidden (B, U, H) float32 or None).
    Self loops are always added to the adjacency; it may be absent when ``gat_layers == 0``.
    """

    def __init__(self, env_cfg: EnvConfig, hidden: int = 256, heads: int = 4, head_dim: int = 64,
                 gat_layers: int = 2, recurrent: bool = True, local_cnn: bool = True,
                 global_cnn: bool = True, fuse_encoder: bool = False,
                 shared_satellite: bool = False, battery_gated_self: bool = False,
                 station_features: bool = False, local_first_stride: int = 1,
                 local_second_channels: int = PAPER_LOCAL_SECOND_CHANNELS):
        super().__init__()
        self.encoder = ObservationEncoder(env_cfg, hidden, local_cnn, global_cnn,
                                          shared_satellite, fuse=fuse_encoder,
                                          battery_gated_self=battery_gated_self,
                                          station_features=station_features,
                                          local_first_stride=local_first_stride,
                                          local_second_channels=local_second_channels)
        dims = [self.encoder.out_dim]
        self.gat = nn.ModuleList()
        for _ in range(gat_layers):
            self.gat.append(GraphAttention(dims[-1], heads, head_dim, hidden))
            dims.append(hidden)
        self.hidden_size = hidden if recurrent else 0
        self.memory = nn.GRUCell(sum(dims), hidden) if recurrent else mlp(sum(dims), (hidden,))
        self.q_head = nn.Linear(hidden, NUM_ACTIONS)

    def initial_hidden(self, batch: int, num_uavs: int) -> Tensor | None:
        """Zeros (B, U, H) on the model's device, or None when not recurrent."""
        if not self.hidden_size:
            return None
        return torch.zeros(batch, num_uavs, self.hidden_size, device=self.q_head.weight.device)

    def forward(self, inp: dict[str, Tensor], hidden: Tensor | None = None
                ) -> tuple[Tensor, Tensor | None]:
        e = self.encoder(inp)
        B, U = e.shape[:2]
        features = [e]
        if len(self.gat):
            eye = torch.eye(U, dtype=torch.bool, device=e.device)
            mask = inp["adjacency"].bool() | eye
            for layer in self.gat:
                features.append(layer(features[-1], mask))
        g = torch.cat(features, dim=-1).flatten(0, 1)                      # (B·U, ·)
        if self.hidden_size:
            h = self.initial_hidden(B, U) if hidden is None else hidden
            h = h.flatten(0, 1).to(g.dtype)
            new_hidden = self.memory(g, h)
            out = new_hidden
            new_hidden = new_hidden.float().view(B, U, -1)
        else:
            out, new_hidden = self.memory(g), None
        return self.q_head(out).float().view(B, U, NUM_ACTIONS), new_hidden
