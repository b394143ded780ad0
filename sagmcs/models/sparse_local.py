"""The local CNN (conv k3 stride 1 → ReLU → conv k3 stride 2 → ReLU → Linear) on its sparse input,
with the values of the dense layers.

A local window is mostly zeros: outside the observation disc, and inside it wherever no PoI,
obstacle or other UAV is (at the paper's scale about 5 % of a window's cells are non-zero).
Wherever a conv's receptive field holds only zeros its output is the same for every agent: the
first conv gives ReLU(b₁), the second conv on that background a fixed map c₂ (fixed per position:
the zero padding at the window's edge differs from ReLU(b₁)). So the first Linear's output is

    W·y₂ + b = (W·c₂ + b) + Σ over active positions q of W_q·(y₂[q] − c₂[q])

where a second-conv output position q is *active* when its 5 × 5 input patch has a non-zero cell
(about 18 % of the 14 × 14 positions at the paper's scale). Only those are computed: each
patch's first conv (its 3 × 3 outputs) is one GEMM row, the second conv another, and the Linear
a GEMM per position q over its active agents. The same function as the dense layers (to float
rounding; tests/models/test_sparse_local.py), with about a quarter of their FLOPs
(docs/benchmarks.md). Gradients flow to every parameter through ordinary autograd ops, except
the per-position Linear, whose backward is written out (:class:`_PerPosition`).
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np
import torch
from torch import Tensor, nn

#: Whether the local CNN takes this path where it applies (False: always the dense layers, e.g.
#: to compare the two).
ENABLED = True
#: Above this share of active positions the dense layers are used instead (a dense window:
#: the patch GEMMs then do more work than the convs).
MAX_ACTIVE_SHARE = 0.5
PATCH = 5          # a stride-2 k3 conv's output reads 3 first-conv outputs, each 3 input cells


@numba.njit(cache=True, nogil=True)
def _active_positions(x: np.ndarray, Q: int, active: np.ndarray) -> np.ndarray:
    """active[n, qi·Q + qj] = 1 where the input patch of second-conv output (qi, qj) (rows and
    columns 2q − 2 … 2q + 2) has a non-zero cell in any channel; returns the count per q."""
    N, C, S = x.shape[0], x.shape[1], x.shape[2]
    nonzero = np.zeros((S + 4, S + 4), np.uint8)          # padded by 2 on each side
    band = np.zeros((Q, S + 4), np.uint8)
    counts = np.zeros(Q * Q, np.int64)
    for n in range(N):
        nonzero[:] = 0
        for c in range(C):
            for i in range(S):
                for j in range(S):
                    if x[n, c, i, j] != 0:
                        nonzero[i + 2, j + 2] = 1
        for qi in range(Q):
            for j in range(S + 4):
                v = 0
                for r in range(PATCH):
                    v |= nonzero[2 * qi + r, j]
                band[qi, j] = v
        for qi in range(Q):
            for qj in range(Q):
                v = 0
                for s in range(PATCH):
                    v |= band[qi, 2 * qj + s]
                active[n, qi * Q + qj] = v
                counts[qi * Q + qj] += v
    return counts


#: Columns after a patch's cells: 1 where the position's first-conv reads above, below, left of
#: or right of it fall outside the window (the second conv's zero padding, not a conv output).
EDGES = 4
#: What an edge column adds to the first conv's pre-activation at the reads it marks: ReLU
#: then gives exactly 0 there, and a zero gradient.
OUTSIDE = -1e30


@numba.njit(cache=True, nogil=True)
def _gather_patches(x: np.ndarray, Q: int, active: np.ndarray, start: np.ndarray,
                    agent: np.ndarray, position: np.ndarray, patches: np.ndarray) -> None:
    """Row k = start[q] + (its rank among q's active agents): agent[k], position[k] and the
    patch (C, 5, 5) flattened (zero outside the window), then the EDGES columns."""
    N, C, S = x.shape[0], x.shape[1], x.shape[2]
    cells = C * PATCH * PATCH
    row = start.copy()
    for n in range(N):
        for q in range(Q * Q):
            if active[n, q]:
                k = row[q]
                row[q] += 1
                agent[k], position[k] = n, q
                top, left = 2 * (q // Q) - 2, 2 * (q % Q) - 2
                for c in range(C):
                    for r in range(PATCH):
                        i = top + r
                        for s in range(PATCH):
                            j = left + s
                            inside = 0 <= i < S and 0 <= j < S
                            patches[k, (c * PATCH + r) * PATCH + s] = x[n, c, i, j] if inside else 0.0
                patches[k, cells] = 1.0 if top + 1 < 0 else 0.0           # reads row 2q − 1
                patches[k, cells + 1] = 1.0 if top + 3 > S - 1 else 0.0   # reads row 2q + 1
                patches[k, cells + 2] = 1.0 if left + 1 < 0 else 0.0
                patches[k, cells + 3] = 1.0 if left + 3 > S - 1 else 0.0


@lru_cache(maxsize=None)
def _tables(C0: int, C1: int) -> tuple[Tensor, Tensor]:
    """For C0 input and C1 first-conv channels: ``gather`` (C0·25, 9·C1), where each entry of
    the patch → first-conv-outputs matrix comes from in the flattened first-conv weight
    (C1·C0·9 = a zero), and ``edges`` (EDGES, 9·C1), the rows for the edge columns."""
    gather = np.full((C0 * PATCH * PATCH, 9 * C1), C1 * C0 * 9, np.int64)
    for o in range(C1):
        for pr in range(3):
            for pc in range(3):
                for c in range(C0):
                    for kr in range(3):
                        for kc in range(3):
                            gather[(c * PATCH + pr + kr) * PATCH + pc + kc, (pr * 3 + pc) * C1 + o] = \
                                ((o * C0 + c) * 3 + kr) * 3 + kc
    edges = np.zeros((EDGES, 3, 3, C1), np.float32)
    edges[0, 0], edges[1, 2], edges[2, :, 0], edges[3, :, 2] = OUTSIDE, OUTSIDE, OUTSIDE, OUTSIDE
    return torch.from_numpy(gather), torch.from_numpy(edges.reshape(EDGES, 9 * C1))


class _PatchConvs(torch.autograd.Function):
    """y = relu(relu(patches @ w1 + b1) @ w2 + b2), keeping only what the backward needs; ReLU's
    backward as a product with sign(output) (a third of ``threshold_backward``'s time here)."""

    @staticmethod
    def forward(ctx, patches: Tensor, w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor) -> Tensor:
        h = torch.addmm(b1, patches, w1).clamp_(min=0)
        y = torch.addmm(b2, h, w2).clamp_(min=0)
        ctx.save_for_backward(patches, h, w2, y)
        return y

    @staticmethod
    def backward(ctx, grad: Tensor):
        patches, h, w2, y = ctx.saved_tensors
        grad = grad * torch.sign(y)
        grad_w2, grad_b2 = torch.mm(h.t(), grad), grad.sum(0)
        grad_h = torch.mm(grad, w2.t()).mul_(torch.sign(h))
        return None, torch.mm(patches.t(), grad_h), grad_h.sum(0), grad_w2, grad_b2


class _PerPosition(torch.autograd.Function):
    """out[k] = delta[k] @ weight[q] for the rows k of each position q (rows grouped by q)."""

    @staticmethod
    def forward(ctx, delta: Tensor, weight: Tensor, segments: list[tuple[int, int, int]]) -> Tensor:
        w = weight.to(delta.dtype)
        out = delta.new_empty(delta.shape[0], w.shape[2])
        with torch.autocast("cpu", enabled=False):
            for q, s, e in segments:
                torch.mm(delta[s:e], w[q], out=out[s:e])
        ctx.save_for_backward(delta, w)
        ctx.segments, ctx.weight_dtype = segments, weight.dtype
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        delta, w = ctx.saved_tensors
        grad = grad.to(delta.dtype).contiguous()
        grad_delta = torch.empty_like(delta) if ctx.needs_input_grad[0] else None
        grad_w = torch.zeros_like(w) if ctx.needs_input_grad[1] else None
        with torch.autocast("cpu", enabled=False):
            for q, s, e in ctx.segments:
                if grad_delta is not None:
                    torch.mm(grad[s:e], w[q].t(), out=grad_delta[s:e])
                if grad_w is not None:
                    torch.mm(delta[s:e].t(), grad[s:e], out=grad_w[q])
        return grad_delta, None if grad_w is None else grad_w.to(ctx.weight_dtype), None


def applies(convs: nn.Sequential, x: Tensor) -> bool:
    """Whether the local CNN ``convs`` (Conv, ReLU, Conv, ReLU) has the shape this module
    computes (k3, padding 1, strides 1 then 2, biases) and ``x`` is a CPU batch of data."""
    if len(convs) != 4 or x.device.type != "cpu" or x.dim() != 4 or x.requires_grad:
        return False
    first, second = convs[0], convs[2]
    return all(isinstance(c, nn.Conv2d) and c.kernel_size == (3, 3) and c.padding == (1, 1)
               and c.dilation == (1, 1) and c.groups == 1 and c.bias is not None
               and c.padding_mode == "zeros" for c in (first, second)) \
        and first.stride == (1, 1) and second.stride == (2, 2)


def _active_patches(x: Tensor, Q: int):
    """(agent, position, patches, rows) of the active second-conv positions of x, grouped by
    position (position q's rows are rows[q]:rows[q + 1]); None when more than
    MAX_ACTIVE_SHARE of them are active."""
    data = x.detach().float().contiguous().numpy()
    N, C0 = data.shape[:2]
    active = np.empty((N, Q * Q), np.uint8)
    counts = _active_positions(data, Q, active)
    K = int(counts.sum())
    if K > MAX_ACTIVE_SHARE * N * Q * Q:
        return None
    rows = np.concatenate([[0], np.cumsum(counts)])
    agent, position = np.empty(K, np.int64), np.empty(K, np.int64)
    patches = np.empty((K, C0 * PATCH * PATCH + EDGES), np.float32)
    _gather_patches(data, Q, active, rows[:-1], agent, position, patches)
    return torch.from_numpy(agent), torch.from_numpy(position), torch.from_numpy(patches), rows.tolist()


def active_share(x: Tensor) -> float:
    """The share of second-conv output positions of windows x (N, C0, S, S) that are active."""
    Q = (x.shape[-1] - 1) // 2 + 1
    active = np.empty((x.shape[0], Q * Q), np.uint8)
    return float(_active_positions(x.detach().float().contiguous().numpy(), Q, active).sum()
                 / active.size)


def _cast(*tensors: Tensor) -> tuple[Tensor, ...]:
    """The tensors in CPU autocast's dtype where it is on (the Functions here run outside it)."""
    if not torch.is_autocast_enabled("cpu"):
        return tensors
    return tuple(t.to(torch.get_autocast_dtype("cpu")) for t in tensors)


def first_linear(convs: nn.Sequential, linear: nn.Linear, x: Tensor) -> Tensor | None:
    """``linear(relu(conv₂(relu(conv₁(x)))).flatten(1))`` of x (N, C0, S, S) computed on the
    active positions only; None when more than MAX_ACTIVE_SHARE of them are active."""
    conv1, conv2 = convs[0], convs[2]
    N, C0, S, _ = x.shape
    C1, C2, Q = conv1.out_channels, conv2.out_channels, (S - 1) // 2 + 1
    found = _active_patches(x, Q)
    if found is None:
        return None
    agent, position, patches, rows = found
    gather, edges = _tables(C0, C1)

    # both convs on the active patches: (K, C0·25 + EDGES) → (K, 9·C1) → (K, C2)
    w1 = torch.cat([torch.cat([conv1.weight.flatten(), conv1.weight.new_zeros(1)])[gather],
                    edges.to(conv1.weight.dtype)])
    w2 = conv2.weight.permute(2, 3, 1, 0).reshape(9 * C1, C2)
    with torch.autocast("cpu", enabled=False):
        y2 = _PatchConvs.apply(*_cast(patches.to(x.dtype), w1, conv1.bias.repeat(9), w2, conv2.bias))

    # the background every agent shares, and each active position's difference from it
    background = torch.relu(conv1.bias)[None, :, None, None].expand(1, C1, S, S)
    background = torch.relu(conv2(background))                                 # (1, C2, Q, Q)
    delta = y2 - background[0].permute(1, 2, 0).reshape(Q * Q, C2).to(y2.dtype)[position]
    weight = linear.weight.view(-1, C2, Q, Q).permute(2, 3, 1, 0).reshape(Q * Q, C2, -1)
    segments = [(q, rows[q], rows[q + 1]) for q in range(Q * Q) if rows[q + 1] > rows[q]]
    per_agent = _PerPosition.apply(delta, weight.contiguous(), segments)       # (K, out)
    base = nn.functional.linear(background.flatten(1), linear.weight, linear.bias)
    return base.to(per_agent.dtype).expand(N, -1).contiguous().index_add(0, agent, per_agent)
