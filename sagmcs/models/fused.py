"""Conv2d+ReLU as one oneDNN kernel on CPU, with the same values and gradients as
``relu(conv2d(x))``.

The ReLU after each conv of the local window encoder is a memory-bound pass over the largest
activation of the model (384 × 16 × 15 × 15 at the ``small`` preset); oneDNN applies it while the
conv's output is still in registers. Measured with ``sagmcs bench learner`` (docs/benchmarks.md).
Elsewhere (a GPU, a torch without the oneDNN op) :func:`conv_relu` is plain conv then ReLU.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

_FUSED_OP = getattr(getattr(torch.ops, "mkldnn", None), "_convolution_pointwise", None)
#: Whether torch.export (the ONNX exporter) is tracing; older torch has no flag and no need.
exporting = getattr(torch.compiler, "is_exporting", lambda: False)


class _ConvReLU(torch.autograd.Function):
    """y = relu(conv2d(x, w, b)); backward: the ReLU mask on the incoming gradient, then the
    conv's own backward (only the gradients autograd asks for)."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, stride: list[int],
                padding: list[int]) -> Tensor:
        y = _FUSED_OP(x, weight, bias, padding, stride, [1, 1], 1, "relu", [], "")
        ctx.save_for_backward(x, weight, y)
        ctx.stride, ctx.padding = stride, padding
        return y

    @staticmethod
    def backward(ctx, grad: Tensor):
        x, weight, y = ctx.saved_tensors
        grad = torch.ops.aten.threshold_backward(grad, y, 0)
        needs = ctx.needs_input_grad
        gx, gw, gb = torch.ops.aten.convolution_backward(
            grad, x, weight, [weight.shape[0]], ctx.stride, ctx.padding, [1, 1], False, [0, 0],
            1, [needs[0], needs[1], needs[2]])
        return gx, gw, gb, None, None


if _FUSED_OP is not None:
    from torch.utils.flop_counter import conv_flop_count, register_flop_formula

    @register_flop_formula(_FUSED_OP)
    def _fused_flops(x_shape, w_shape, *args, out_shape=None, **kwargs) -> int:
        """What FlopCounterMode counts for the fused op: its conv's FLOPs (bench learner)."""
        return conv_flop_count(x_shape, w_shape, out_shape, transposed=False)


#: Input positions (N·H·W) from which the fused kernel is faster; below it, its fixed cost per
#: call outweighs the saved ReLU pass (one thread on the Xeon: 0.97 against 0.88 ms for the local
#: encoder at N = 24 agents, 6.2 against 8.4 ms at the learner's N = 384).
MIN_POSITIONS = 16_384


def bf16_kernels() -> bool:
    """Whether oneDNN runs bf16 convolutions on this CPU (it needs AVX512BW/VL/DQ or
    AVX-NE-CONVERT; an AVX2-only CPU has neither, and the fused op then fails)."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def fusable(conv: nn.Conv2d, x: Tensor) -> bool:
    """Whether ``conv_relu`` takes the fused kernel for this conv and input (under bf16 autocast
    only where oneDNN has bf16 kernels: elsewhere the plain conv's own bf16 path runs)."""
    if torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16 \
            and not bf16_kernels():
        return False
    if exporting():     # ONNX export: the plain conv + ReLU (same values)
        return False
    return (_FUSED_OP is not None and x.device.type == "cpu" and x.dim() == 4
            and x.dtype in (torch.float32, torch.bfloat16)              # oneDNN has no float64
            and x.shape[0] * x.shape[2] * x.shape[3] >= MIN_POSITIONS
            and conv.bias is not None and conv.groups == 1 and tuple(conv.dilation) == (1, 1)
            and conv.padding_mode == "zeros" and not isinstance(conv.padding, str))


def conv_relu(conv: nn.Conv2d, x: Tensor) -> Tensor:
    """relu(conv(x)), fused on CPU; under CPU autocast the inputs are cast as autocast would."""
    if not fusable(conv, x):
        return torch.relu(conv(x))
    weight, bias = conv.weight, conv.bias
    if torch.is_autocast_enabled("cpu"):
        dtype = torch.get_autocast_dtype("cpu")
        x, weight, bias = x.to(dtype), weight.to(dtype), bias.to(dtype)
    return _ConvReLU.apply(x, weight, bias, list(conv.stride), list(conv.padding))
