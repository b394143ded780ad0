"""Building blocks shared by every model: grid encoders, the per-agent satellite view, the
observation encoder and masked multi-head attention (DESIGN §2.1).

Shapes: B = envs (or sampled joint transitions), U = UAVs, S = local window side, Ls = satellite
side, D = self features. Encoders run on all B·U agents at once, parameters shared across agents.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn

from sagmcs.config import EnvConfig
from sagmcs.models import sparse_local
from sagmcs.models.fused import conv_relu, exporting

#: (out_channels, stride) of the k3 convs; padding 1 keeps every window S ≥ 1 valid.
LOCAL_CONVS = ((16, 1), (32, 2))
PAPER_LOCAL_SECOND_CHANNELS = LOCAL_CONVS[1][0]
GLOBAL_CONVS = ((16, 1), (32, 2), (32, 1), (64, 2), (64, 2))


def local_convs(first_stride: int = 1,
                second_channels: int = PAPER_LOCAL_SECOND_CHANNELS) -> tuple[tuple[int, int], ...]:
    """LOCAL_CONVS with the first conv's stride and the second's output channels set
    (``model.local_first_stride``, ``model.local_second_channels``)."""
    (channels, _), (_, stride) = LOCAL_CONVS
    return ((channels, first_stride), (second_channels, stride))


def mlp(in_dim: int, widths: Sequence[int]) -> nn.Sequential:
    """Linear+ReLU layers in_dim → widths[0] → … → widths[-1]."""
    layers: list[nn.Module] = []
    for width in widths:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    return nn.Sequential(*layers)


def conv_stack(in_channels: int, convs: Sequence[tuple[int, int]]) -> nn.Sequential:
    """Conv(k3, padding 1)+ReLU per (out_channels, stride)."""
    layers: list[nn.Module] = []
    for out_channels, stride in convs:
        layers += [nn.Conv2d(in_channels, out_channels, 3, stride, padding=1), nn.ReLU()]
        in_channels = out_channels
    return nn.Sequential(*layers)


def compress_data(grid: Tensor, channel_dim: int) -> Tensor:
    """log1p of the PoI-data channel (channel 0): raw sums of d(k) grow with how many PoIs share
    a cell or block; the other channels (obstacles, UAVs, the −1 mark) pass unchanged."""
    data, rest = grid.narrow(channel_dim, 0, 1), grid.narrow(channel_dim, 1, grid.shape[channel_dim] - 1)
    return torch.cat([torch.log1p(data), rest], dim=channel_dim)


class GridEncoder(nn.Module):
    """(N, C, H, W) → (N, widths[-1]): a conv stack (none = an MLP on the flattened grid), flatten,
    then Linear+ReLU layers. The flatten size comes from a dummy forward at init. The convs run
    in channels_last (≈1.5–3× faster on CPU here), each with its ReLU as one oneDNN kernel where
    that pays (:mod:`sagmcs.models.fused`); the values are those of the plain layers."""

    def __init__(self, in_shape: tuple[int, int, int], convs: Sequence[tuple[int, int]],
                 widths: Sequence[int]):
        super().__init__()
        self.convs = conv_stack(in_shape[0], convs)
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, *in_shape)).numel()
        self.fcs = mlp(flat, widths)
        self.out_dim = widths[-1]

    def forward(self, grid: Tensor) -> Tensor:
        if not len(self.convs):
            return self.fcs(grid.flatten(1))
        if sparse_local.applies(self.convs, grid):
            first = sparse_local.first_linear(self.convs, self.fcs[0], grid)
            if first is not None:
                return self.fcs[1:](first)
        feature = grid.contiguous(memory_format=torch.channels_last)
        for conv in self.convs[::2]:                          # (Conv2d, ReLU) pairs
            feature = conv_relu(conv, feature)
        return self.fcs[1:](self._first_fc(feature))

    def _first_fc(self, feature: Tensor) -> Tensor:
        """The first Linear on the channels_last conv output (N, C, H, W). The layer's weight has
        its columns in (C, H, W) order (the checkpoints' layout); one of the two operands has to
        be permuted to match the other, and the smaller one is: for a large batch (the learner)
        the weight's columns go to (H, W, C) and the activations flatten as a view, which also
        spares the backward pass a copy back to channels_last (≈ 20 % of the local CNN's time in
        bf16); for a small one (acting) the activations are copied to (C, H, W)."""
        first, (N, C, H, W) = self.fcs[0], feature.shape
        if N <= first.out_features or exporting():   # ONNX: one size-free path
            return first(feature.flatten(1))
        weight = first.weight
        if torch.is_autocast_enabled(weight.device.type):     # permute the half-size copy
            weight = weight.to(torch.get_autocast_dtype(weight.device.type))
        weight = weight.view(-1, C, H, W).permute(0, 2, 3, 1).flatten(1)
        return nn.functional.linear(feature.permute(0, 2, 3, 1).flatten(1), weight, first.bias)


def agent_views(satellite: Tensor, satellite_cell: Tensor) -> Tensor:
    """The per-agent global view (B, U, 3, Ls, Ls) from the shared map (B, 3, Ls, Ls) and each
    agent's snapshot block (B, U, 2): channel 2 of the agent's own block holds −1 (the torch twin
    of ``sagmcs.env.observe.global_view``)."""
    B, _, Ls, _ = satellite.shape
    blocks = torch.arange(Ls, device=satellite.device)
    own = ((satellite_cell[..., 0, None, None] == blocks[:, None])
           & (satellite_cell[..., 1, None, None] == blocks[None, :]))          # (B, U, Ls, Ls)
    uav_layer = torch.where(own, -1.0, satellite[:, None, 2]).to(satellite.dtype)
    static = satellite[:, None, :2].expand(-1, own.shape[1], -1, -1, -1)
    return torch.cat([static, uav_layer[:, :, None]], dim=2)


class SatelliteEncoder(nn.Module):
    """(satellite (B, 3, Ls, Ls), satellite_cell (B, U, 2)) → (B, U, out_dim).

    Per-agent (default, the paper's): the grid encoder runs on each agent's marked view.
    Shared (``shared=True``): the grid encoder runs once per env on the unmarked map, and its
    embedding is concatenated with a learned embedding of the agent's own block (one-hot row and
    column → Linear → ReLU, ``cell_dim`` wide), which carries what the −1 mark carried.
    """

    def __init__(self, size: int, convs: Sequence[tuple[int, int]], widths: Sequence[int],
                 shared: bool = False, cell_dim: int = 0):
        super().__init__()
        self.shared = shared
        self.grid = GridEncoder((3, size, size), convs, widths)
        self.out_dim = self.grid.out_dim
        if shared:
            self.row = nn.Embedding(size, cell_dim)            # one-hot row → Linear, no bias
            self.col = nn.Embedding(size, cell_dim)
            self.cell_bias = nn.Parameter(torch.zeros(cell_dim))
            self.out_dim += cell_dim

    def forward(self, satellite: Tensor, satellite_cell: Tensor) -> Tensor:
        B, U = satellite_cell.shape[:2]
        if not self.shared:
            views = agent_views(satellite, satellite_cell).flatten(0, 1)
            return self.grid(views).view(B, U, -1)
        env_embedding = self.grid(satellite)[:, None].expand(-1, U, -1)
        cell = self.row(satellite_cell[..., 0]) + self.col(satellite_cell[..., 1]) + self.cell_bias
        return torch.cat([env_embedding, torch.relu(cell).to(env_embedding.dtype)], dim=-1)


#: Width of :func:`nearest_station_features`.
STATION_FEATURES = 5


def nearest_station_features(own: Tensor) -> Tensor:
    """(…, 5) from an agent's self observation (…, 5 + 2C) (φ at index 4, then (Δx, Δy)/L to
    every station): the unit vector to the nearest station, its distance /L, and that unit vector
    times the battery need 1 − φ. The nearest station's direction is an argmin and an atan2 away
    from the raw offsets, which a small MLP fits poorly; here it is given, and need × direction
    (what decides whether to head home) is linear in it."""
    delta = own[..., 5:].unflatten(-1, (-1, 2))                              # (…, C, 2)
    nearest = (delta * delta).sum(-1).argmin(-1, keepdim=True)                # (…, 1)
    d = delta.gather(-2, nearest[..., None].expand(*nearest.shape, 2)).squeeze(-2)
    dist = d.norm(dim=-1, keepdim=True)
    unit = d / dist.clamp(min=1e-6)
    return torch.cat([unit, dist, (1.0 - own[..., 4:5]) * unit], dim=-1)


class ObservationEncoder(nn.Module):
    """inp → e (B, U, out_dim) = concat(e_local, e_global, e_self) (eq. 9), optionally followed by
    a fusing Linear+ReLU (the baselines' MLP encoder).

    Widths from ``hidden`` H: local FC (H, H/2), global FC H/2 (CNN) or (H, H/2) (MLP), self FC H/4,
    cell embedding H/4; H = 256 gives the paper's 256/128, 128 and 64. ``local_cnn=False`` is the
    -ms ablation (paper Table 3 and DESIGN: only the local CNN becomes an MLP); the baselines turn
    both CNNs into MLPs and fuse. ``local_first_stride``: the local CNN's first conv stride;
    ``local_second_channels``: its second conv's output channels.
    """

    def __init__(self, env_cfg: EnvConfig, hidden: int, local_cnn: bool, global_cnn: bool,
                 shared_satellite: bool = False, fuse: bool = False, battery_gated_self: bool = False,
                 station_features: bool = False, local_first_stride: int = 1,
                 local_second_channels: int = PAPER_LOCAL_SECOND_CHANNELS):
        super().__init__()
        self.battery_gated_self = battery_gated_self
        self.station_features = station_features
        S, half, quarter = env_cfg.window, max(hidden // 2, 1), max(hidden // 4, 1)
        convs = local_convs(local_first_stride, local_second_channels) if local_cnn else ()
        self.local_net = GridEncoder((3, S, S), convs, (hidden, half))
        self.global_net = SatelliteEncoder(
            env_cfg.satellite_size, GLOBAL_CONVS if global_cnn else (),
            (half,) if global_cnn else (hidden, half), shared=shared_satellite, cell_dim=quarter)
        self_dim = env_cfg.self_dim * (2 if battery_gated_self else 1)
        self.self_net = mlp(self_dim + (STATION_FEATURES if station_features else 0), (quarter,))
        self.out_dim = self.local_net.out_dim + self.global_net.out_dim + quarter
        self.fuse = mlp(self.out_dim, (hidden,)) if fuse else nn.Identity()
        if fuse:
            self.out_dim = hidden

    def forward(self, inp: dict[str, Tensor]) -> Tensor:
        B, U = inp["self"].shape[:2]
        e_local = self.local_net(compress_data(inp["local"], 2).flatten(0, 1)).view(B, U, -1)
        e_global = self.global_net(compress_data(inp["satellite"], 1), inp["satellite_cell"])
        own = inp["self"]
        if self.battery_gated_self:       # (1 − φ)·self: battery × direction terms become linear
            own = torch.cat([own, (1.0 - own[..., 4:5]) * own], dim=-1)
        if self.station_features:
            own = torch.cat([own, nearest_station_features(inp["self"])], dim=-1)
        e_self = self.self_net(own)
        return self.fuse(torch.cat([e_local, e_global.to(e_local.dtype), e_self.to(e_local.dtype)],
                                   dim=-1))


def masked_attention(q: Tensor, k: Tensor, v: Tensor, mask: Tensor) -> Tensor:
    """Multi-head dot-product attention restricted by a mask.

    q (B, U, h, d), k and v (B, V, h, d), mask (B, U, V) bool (True = i may attend to j) →
    (B, U, h, d). Logits are scaled by 1/√d; masked entries get weight exactly 0, so a
    non-neighbour's keys and values cannot change the output; a row with no allowed entry
    yields 0 (never NaN).
    """
    logits = torch.einsum("buhd,bvhd->bhuv", q, k) / math.sqrt(q.shape[-1])
    allowed = mask[:, None]                                               # (B, 1, U, V)
    logits = logits.masked_fill(~allowed, torch.finfo(logits.dtype).min)
    weights = torch.softmax(logits, dim=-1) * allowed
    return torch.einsum("bhuv,bvhd->buhd", weights.to(v.dtype), v)


class GraphAttention(nn.Module):
    """One graph-attention layer (eq. 10–11): q/k/v = ReLU(Linear), ``heads`` × ``head_dim``,
    masked softmax over neighbours, output ReLU(Linear → out_dim).

    x (B, U, in_dim), mask (B, U, V), context (B, V, context_dim) for keys/values (default x)
    → (B, U, out_dim).
    """

    def __init__(self, in_dim: int, heads: int, head_dim: int, out_dim: int,
                 context_dim: int | None = None):
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        width = heads * head_dim
        self.query = mlp(in_dim, (width,))
        self.key = mlp(context_dim or in_dim, (width,))
        self.value = mlp(context_dim or in_dim, (width,))
        self.out = mlp(width, (out_dim,))

    def forward(self, x: Tensor, mask: Tensor, context: Tensor | None = None) -> Tensor:
        context = x if context is None else context
        split = lambda t: t.view(*t.shape[:2], self.heads, self.head_dim)  # noqa: E731
        mixed = masked_attention(split(self.query(x)), split(self.key(context)),
                                 split(self.value(context)), mask)
        return self.out(mixed.flatten(2))
