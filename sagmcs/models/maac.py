"""MAAC baseline: actor–attention-critic (Iqbal & Sha 2019), parameter-shared (DESIGN §2.1).

Actor (decentralised): MLP encoder of the agent's own observation → logits over 17 actions.
Critic (centralised, all UAVs, no adjacency):
    s_i = ReLU(Linear(enc(o_i)))                      the agent's state embedding
    z_j = ReLU(Linear(concat(enc(o_j), onehot(a_j)))) every agent's (obs, action) embedding
    x_i = attention(query s_i, keys/values z_j, j ≠ i)
    Q_i(o, a_{-i}, ·) = MLP(concat(s_i, x_i))         (B, U, 17): Q for every action of agent i
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from sagmcs.config import EnvConfig
from sagmcs.env.physics import NUM_ACTIONS
from sagmcs.models.blocks import GraphAttention, ObservationEncoder, mlp


class MAAC(nn.Module):
    """``actor(inp)`` → logits (B, U, 17); ``critic(inp, actions (B, U) int64)`` → q (B, U, 17);
    ``forward(inp, hidden)`` → (actor logits, None) so acting code treats every model alike.
    Both use flat MLP encoders over local window, per-agent global view and self features."""

    hidden_size = 0

    def __init__(self, env_cfg: EnvConfig, hidden: int = 256, heads: int = 4, head_dim: int = 64,
                 shared_satellite: bool = False, battery_gated_self: bool = False,
                 station_features: bool = False):
        super().__init__()

        def encoder() -> ObservationEncoder:
            return ObservationEncoder(env_cfg, hidden, local_cnn=False, global_cnn=False,
                                      shared_satellite=shared_satellite, fuse=True,
                                      battery_gated_self=battery_gated_self,
                                      station_features=station_features)

        self.actor_encoder = encoder()
        self.actor_head = nn.Sequential(mlp(hidden, (hidden,)), nn.Linear(hidden, NUM_ACTIONS))
        self.critic_encoder = encoder()
        self.state_embed = mlp(hidden, (hidden,))
        self.obs_action_embed = mlp(hidden + NUM_ACTIONS, (hidden,))
        self.critic_attention = GraphAttention(hidden, heads, head_dim, hidden)
        self.critic_head = nn.Sequential(mlp(2 * hidden, (hidden,)), nn.Linear(hidden, NUM_ACTIONS))

    def initial_hidden(self, batch: int, num_uavs: int) -> None:
        return None

    def actor(self, inp: dict[str, Tensor]) -> Tensor:
        return self.actor_head(self.actor_encoder(inp)).float()

    def critic(self, inp: dict[str, Tensor], actions: Tensor) -> Tensor:
        e = self.critic_encoder(inp)
        U = e.shape[1]
        state = self.state_embed(e)
        obs_action = self.obs_action_embed(
            torch.cat([e, F.one_hot(actions.long(), NUM_ACTIONS).to(e.dtype)], dim=-1))
        others = ~torch.eye(U, dtype=torch.bool, device=e.device).expand(e.shape[0], U, U)
        attended = self.critic_attention(state, others, context=obs_action)
        return self.critic_head(torch.cat([state, attended], dim=-1)).float()

    def forward(self, inp: dict[str, Tensor], hidden: Tensor | None = None
                ) -> tuple[Tensor, None]:
        return self.actor(inp), None
