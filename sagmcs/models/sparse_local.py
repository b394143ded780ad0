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
patch's first conv is three GEMM rows (one per output row, :class:`_PatchConvs`), the second
conv one, and the Linear a GEMM per position q over its active agents (:class:`_PerPosition`).
The same function as the dense layers (to float rounding; tests/models/test_sparse_local.py),
with about a quarter of their FLOPs at the paper's sparsity; `paper-cpu`'s learner makes about 1.6× the updates/s
(docs/benchmarks.md). The two Functions have their backward written out; the weights' layout
changes are ordinary autograd ops, so every parameter gets its gradient.
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np
import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from sagmcs.models.fused import MIN_POSITIONS, exporting

#: Whether the local CNN takes this path where it applies (False: always the dense layers, e.g.
#: to compare the two).
ENABLED = True
#: How many times :func:`first_linear` computed (did not fall back): the bench reports it.
computed = 0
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


@numba.njit(cache=True, nogil=True)
def _gather_patches(x: np.ndarray, Q: int, active: np.ndarray, start: np.ndarray,
                    agent: np.ndarray, position: np.ndarray, patches: np.ndarray) -> None:
    """Row k = start[q] + (its rank among q's active agents): agent[k], position[k] and the
    patch, rows first ((row, channel, column) flattened, zero outside the window), so that the
    3 patch rows each first-conv output row reads are contiguous columns."""
    N, C, S = x.shape[0], x.shape[1], x.shape[2]
    row = start.copy()
    for n in range(N):
        for q in range(Q * Q):
            if active[n, q]:
                k = row[q]
                row[q] += 1
                agent[k], position[k] = n, q
                top, left = 2 * (q // Q) - 2, 2 * (q % Q) - 2
                for r in range(PATCH):
                    i = top + r
                    for c in range(C):
                        for s in range(PATCH):
                            j = left + s
                            inside = 0 <= i < S and 0 <= j < S
                            patches[k, (r * C + c) * PATCH + s] = x[n, c, i, j] if inside else 0.0


@lru_cache(maxsize=None)
def _row_gather(C0: int, C1: int) -> Tensor:
    """(3·C0·5, 3·C1): where each entry of the matrix from 3 patch rows to one row of 3 × C1
    first-conv outputs comes from in the flattened first-conv weight (C1·C0·9 = a zero). The
    same matrix serves all 3 output rows of a patch."""
    gather = np.full((3 * C0 * PATCH, 3 * C1), C1 * C0 * 9, np.int64)
    for o in range(C1):
        for pc in range(3):
            for c in range(C0):
                for kr in range(3):
                    for kc in range(3):
                        gather[(kr * C0 + c) * PATCH + pc + kc, pc * C1 + o] = ((o * C0 + c) * 3 + kr) * 3 + kc
    return torch.from_numpy(gather)


class _PatchConvs(torch.autograd.Function):
    """y = relu(Σ_r relu(patches_r @ w1 + b1) · masks @ w2[r] + b2): the first conv's 3 output
    rows of each patch (r = 0, 1, 2, from patch rows r … r + 2), zero where the second conv
    reads its padding (``edges``), then the second conv. ReLU's backward multiplies by
    sign(output), a third of ``threshold_backward``'s time here; the backward reuses the saved
    activations' memory, so it runs once."""

    @staticmethod
    def forward(ctx, patches: Tensor, w1: Tensor, b1: Tensor, w2: Tensor, b2: Tensor,
                edges: "Edges") -> Tensor:
        width = w1.shape[0]                                    # 3 patch rows
        step = width // 3
        h = [torch.addmm(b1, patches[:, r * step:r * step + width], w1).clamp_(min=0)
             for r in range(3)]
        edges.zero(h)
        y = torch.addmm(b2, h[0], w2[0])
        for r in (1, 2):
            y.addmm_(h[r], w2[r])
        y.clamp_(min=0)
        ctx.save_for_backward(patches, w1, w2, y, *h)
        ctx.spent = False
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        if ctx.spent:
            raise RuntimeError("sparse_local: the local CNN's backward runs once (retain_graph "
                               "is not supported on this path)")
        ctx.spent = True
        patches, w1, w2, y, *h = ctx.saved_tensors
        width = w1.shape[0]
        step = width // 3
        with torch.autocast("cpu", enabled=False):         # a backward called under autocast
            grad = grad.to(y.dtype) * torch.sign(y)
            grad_w2 = torch.stack([torch.mm(h[r].t(), grad) for r in range(3)])
            grad_w1, grad_b1 = torch.zeros_like(w1), h[0].new_zeros(h[0].shape[1])
            for r in range(3):
                grad_h = torch.mm(grad, w2[r].t()).mul_(h[r].sign_())
                grad_w1.addmm_(patches[:, r * step:r * step + width].t(), grad_h)
                grad_b1 += grad_h.sum(0)
        return None, grad_w1, grad_b1, grad_w2, grad.sum(0), None


class Edges:
    """Where the second conv reads its zero padding, not first-conv outputs: first-conv row 0
    (or 2) of the positions in the top (or bottom) row, column 0 (or 2) of those in the left (or
    right) column. Rows are grouped by position, so each of the first two is one row range."""

    def __init__(self, S: int, Q: int, C1: int, rows: list[int], position: Tensor):
        self.C1 = C1
        self.top = (rows[0], rows[Q])
        self.bottom = (rows[Q * (Q - 1)], rows[Q * Q]) if 2 * Q - 1 > S - 1 else (0, 0)
        column = position % Q
        self.left = (column != 0)[:, None]
        self.right = (column != Q - 1)[:, None] if 2 * Q - 1 > S - 1 else None

    def zero(self, h: list[Tensor]) -> None:
        h[0][self.top[0]:self.top[1]] = 0
        h[2][self.bottom[0]:self.bottom[1]] = 0
        for part in h:
            part[:, :self.C1].mul_(self.left.to(part.dtype))
            if self.right is not None:
                part[:, 2 * self.C1:].mul_(self.right.to(part.dtype))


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
    @once_differentiable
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
    """Whether this path is on (``ENABLED``, not inside an ONNX export), the local CNN ``convs``
    (Conv, ReLU, Conv, ReLU) has the shape this module computes (k3, padding 1, strides 1 then
    2, biases) and ``x`` is a CPU batch of data with at least ``fused.MIN_POSITIONS`` positions
    (below that the dense layers are as fast)."""
    if (not ENABLED or exporting() or len(convs) != 4 or x.device.type != "cpu" or x.dim() != 4
            or x.requires_grad or x.shape[0] * x.shape[2] * x.shape[3] < MIN_POSITIONS):
        return False
    first, second = convs[0], convs[2]
    return all(isinstance(c, nn.Conv2d) and c.kernel_size == (3, 3) and c.padding == (1, 1)
               and c.dilation == (1, 1) and c.groups == 1 and c.bias is not None
               and c.padding_mode == "zeros" for c in (first, second)) \
        and first.stride == (1, 1) and second.stride == (2, 2)


def _numpy(x: Tensor) -> np.ndarray:
    """x as a contiguous numpy array in its own precision (float64 stays float64)."""
    x = x.detach()
    return (x if x.dtype in (torch.float32, torch.float64) else x.float()).contiguous().numpy()


def _active_patches(x: Tensor, Q: int):
    """(agent, position, patches, rows) of the active second-conv positions of x, grouped by
    position (position q's rows are rows[q]:rows[q + 1]); None when more than
    MAX_ACTIVE_SHARE of them are active."""
    data = _numpy(x)
    N, C0 = data.shape[:2]
    active = np.empty((N, Q * Q), np.uint8)
    counts = _active_positions(data, Q, active)
    K = int(counts.sum())
    if K > MAX_ACTIVE_SHARE * N * Q * Q:
        return None
    rows = np.concatenate([[0], np.cumsum(counts)])
    agent, position = np.empty(K, np.int64), np.empty(K, np.int64)
    patches = np.empty((K, PATCH * C0 * PATCH), data.dtype)
    _gather_patches(data, Q, active, rows[:-1], agent, position, patches)
    return torch.from_numpy(agent), torch.from_numpy(position), torch.from_numpy(patches), rows.tolist()


def active_share(x: Tensor) -> float:
    """The share of second-conv output positions of windows x (N, C0, S, S) that are active."""
    Q = (x.shape[-1] - 1) // 2 + 1
    active = np.empty((x.shape[0], Q * Q), np.uint8)
    return float(_active_positions(_numpy(x), Q, active).sum()
                 / active.size)


def _cast(*tensors: Tensor) -> tuple[Tensor, ...]:
    """The tensors in CPU autocast's dtype where it is on (the Functions here run outside it)."""
    if not torch.is_autocast_enabled("cpu"):
        return tensors
    return tuple(t.to(torch.get_autocast_dtype("cpu")) for t in tensors)


def first_linear(convs: nn.Sequential, linear: nn.Linear, x: Tensor) -> Tensor | None:
    """``linear(relu(conv₂(relu(conv₁(x)))).flatten(1))`` of x (N, C0, S, S) computed on the
    active positions only; None when more than MAX_ACTIVE_SHARE of the batch's positions are
    active."""
    conv1, conv2 = convs[0], convs[2]
    N, C0, S, _ = x.shape
    C1, C2, Q = conv1.out_channels, conv2.out_channels, (S - 1) // 2 + 1
    found = _active_patches(x, Q)
    if found is None:
        return None
    agent, position, patches, rows = found
    global computed
    computed += 1

    # both convs on the active patches: (K, 5·C0·5) → 3 × (K, 3·C1) → (K, C2)
    w1 = torch.cat([conv1.weight.flatten(), conv1.weight.new_zeros(1)])[_row_gather(C0, C1)]
    w2 = conv2.weight.permute(2, 3, 1, 0).reshape(3, 3 * C1, C2)
    edges = Edges(S, Q, C1, rows, position)
    operands = _cast(patches.to(x.dtype), w1, conv1.bias.repeat(3), w2, conv2.bias)
    with torch.autocast("cpu", enabled=False):
        y2 = _PatchConvs.apply(*operands, edges)

    # the background every agent shares, and each active position's difference from it
    background = torch.relu(conv1.bias)[None, :, None, None].expand(1, C1, S, S)
    background = torch.relu(conv2(background))                                 # (1, C2, Q, Q)
    delta = y2 - background[0].permute(1, 2, 0).reshape(Q * Q, C2).to(y2.dtype)[position]
    weight = linear.weight.view(-1, C2, Q, Q).permute(2, 3, 1, 0).reshape(Q * Q, C2, -1)
    segments = [(q, rows[q], rows[q + 1]) for q in range(Q * Q) if rows[q + 1] > rows[q]]
    per_agent = _PerPosition.apply(delta, weight.contiguous(), segments)       # (K, out)
    base = nn.functional.linear(background.flatten(1), linear.weight, linear.bias)
    total = torch.promote_types(per_agent.dtype, torch.float32)        # bf16 sums in float32
    out = base.to(total).expand(N, -1).contiguous().index_add(0, agent, per_agent.to(total))
    return out.to(per_agent.dtype)
