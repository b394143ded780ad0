"""The fused Conv2d+ReLU and the channels_last flatten of the grid encoders compute exactly what
the plain layers compute: values, gradients and whole learner updates."""

import pytest
import torch
from torch import nn

from sagmcs.config import load_config
from sagmcs.models import fused, sparse_local
from sagmcs.models.blocks import GridEncoder
from sagmcs.models.fused import conv_relu, fusable
from tests.learning.test_learner import three_updates

pytestmark = pytest.mark.skipif(fused._FUSED_OP is None, reason="this torch has no oneDNN conv")
fused_op = fused._FUSED_OP
#: oneDNN's bf16 kernels (AVX512BW/VL/DQ or AVX-NE-CONVERT): an AVX2-only CPU has none, and the
#: tests of the fused kernel's bf16 numerics cannot run there; the probe-patched test below checks
#: what such a CPU does instead.
needs_bf16_kernels = pytest.mark.skipif(not fused.bf16_kernels(),
                                        reason="oneDNN has no bf16 kernels on this CPU (AVX2 only)")


def _grads(conv, x, run):
    conv.zero_grad()
    x = x.clone().requires_grad_(True)
    y = run(conv, x)
    (y.float() * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
    return y.detach(), x.grad, conv.weight.grad.clone(), conv.bias.grad.clone()


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("bf16", [False, pytest.param(True, marks=needs_bf16_kernels)])
def test_conv_relu_matches_conv_then_relu_in_values_and_gradients(stride, bf16):
    torch.manual_seed(0)
    conv = nn.Conv2d(3, 8, 3, stride, padding=1)
    x = torch.randn(256, 3, 9, 9).contiguous(memory_format=torch.channels_last)
    assert fusable(conv, x)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        fused_out = _grads(conv, x, conv_relu)
        plain_out = _grads(conv, x, lambda c, v: torch.relu(c(v)))
    assert fused_out[0].dtype == (torch.bfloat16 if bf16 else torch.float32)
    for got, want in zip(fused_out, plain_out):     # the same oneDNN kernels: equal bits
        torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert (fused_out[0] == 0).any() and (fused_out[0] > 0).any()       # the mask was exercised


def test_without_onednn_bf16_kernels_bf16_autocast_takes_the_plain_conv(monkeypatch):
    """An AVX2-only CPU (probe patched): under bf16 autocast the fused op, which would fail
    there, is never called; fp32 still takes it."""
    monkeypatch.setattr(fused, "bf16_kernels", lambda: False)
    calls = []
    monkeypatch.setattr(fused, "_FUSED_OP", lambda *a: calls.append(1) or fused_op(*a))
    conv = nn.Conv2d(3, 8, 3, padding=1)
    x = torch.randn(256, 3, 9, 9)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not fusable(conv, x)
        y = conv_relu(conv, x)
        torch.testing.assert_close(y, torch.relu(conv(x)), rtol=0, atol=0)
    assert not calls and y.dtype == torch.bfloat16
    assert fusable(conv, x)
    conv_relu(conv, x)
    assert calls


def test_conv_relu_backward_runs_when_the_input_needs_no_gradient():
    conv = nn.Conv2d(2, 4, 3, padding=1)
    y = conv_relu(conv, torch.randn(512, 2, 6, 6))
    y.sum().backward()
    assert conv.weight.grad is not None and conv.bias.grad is not None


def test_only_the_gradients_autograd_asks_for_are_computed():
    torch.manual_seed(0)
    conv = nn.Conv2d(3, 8, 3, padding=1)
    conv.bias.requires_grad_(False)
    x = torch.randn(256, 3, 9, 9)
    conv_relu(conv, x).sum().backward()
    weight_grad = conv.weight.grad.clone()
    conv.weight.grad = None
    torch.relu(conv(x)).sum().backward()
    assert conv.bias.grad is None
    torch.testing.assert_close(weight_grad, conv.weight.grad, rtol=0, atol=1e-6)


def test_the_kernel_is_taken_from_min_positions_input_positions_on():
    conv = nn.Conv2d(2, 4, 3, padding=1)
    n = fused.MIN_POSITIONS // (8 * 16)                  # a non-square 8 × 16 grid
    assert fusable(conv, torch.zeros(n, 2, 8, 16)) and not fusable(conv, torch.zeros(n - 1, 2, 8, 16))
    assert fused.MIN_POSITIONS % (8 * 16) == 0


def test_convs_the_kernel_cannot_take_fall_back_to_conv_then_relu():
    x = torch.randn(512, 4, 6, 6)
    assert fusable(nn.Conv2d(4, 4, 3, padding=1), x)
    assert not fusable(nn.Conv2d(4, 4, 3, padding=1), x[:2])         # too small to pay off
    for conv in (nn.Conv2d(4, 4, 3, padding=1, bias=False), nn.Conv2d(4, 4, 3, padding=1, groups=2),
                 nn.Conv2d(4, 4, 3, padding=2, dilation=2), nn.Conv2d(4, 4, 3, padding="same")):
        assert not fusable(conv, x)
        torch.testing.assert_close(conv_relu(conv, x), torch.relu(conv(x)), rtol=0, atol=0)


def test_grid_encoder_flattens_channels_last_like_the_reference_nchw_flatten():
    torch.manual_seed(0)
    encoder = GridEncoder((3, 11, 11), ((16, 1), (32, 2)), (24, 12))
    x = torch.randn(30, 3, 11, 11)            # more rows than the FC's 24 outputs: the weight is permuted
    reference = encoder.fcs(encoder.convs(x).flatten(1))          # the paper's (C, H, W) order
    torch.testing.assert_close(encoder(x), reference, rtol=1e-5, atol=1e-6)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        torch.testing.assert_close(encoder(x).float(), encoder.fcs(encoder.convs(x).flatten(1)).float(),
                                   rtol=2e-2, atol=2e-2)
    small = x[:5]                             # fewer rows: the activations are copied to (C, H, W)
    torch.testing.assert_close(encoder(small), encoder.fcs(encoder.convs(small).flatten(1)),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=needs_bf16_kernels)])
def test_learner_updates_are_the_same_with_and_without_the_fused_kernel(precision, monkeypatch):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)   # emulated is fine
    cfg = load_config("tiny", ["learning.batch_size=32", f"learning.precision={precision}"])
    monkeypatch.setattr(sparse_local, "ENABLED", False)    # the local CNN's convs take the kernel too
    calls = []
    monkeypatch.setattr(fused, "_FUSED_OP", lambda *a: calls.append(1) or fused_op(*a))

    with_kernel = three_updates(cfg)
    assert calls                               # the kernel ran (the batch is large enough)
    monkeypatch.setattr(fused, "_FUSED_OP", None)
    without = three_updates(cfg)
    torch.testing.assert_close(with_kernel[0], without[0], rtol=0, atol=1e-6)
    assert with_kernel[1] == pytest.approx(without[1], rel=1e-6)


def test_flop_counter_counts_the_fused_conv_like_the_plain_one(monkeypatch):
    from torch.utils.flop_counter import FlopCounterMode
    encoder = GridEncoder((3, 9, 9), ((8, 1), (16, 2)), (10,))
    x = torch.randn(256, 3, 9, 9)

    def flops():
        with FlopCounterMode(display=False) as counter:
            encoder(x).sum().backward()
        return counter.get_total_flops()

    with_kernel = flops()
    monkeypatch.setattr(fused, "_FUSED_OP", None)
    assert with_kernel == flops() > 0



def test_conv_relu_runs_under_inference_mode_like_conv_then_relu():
    conv = nn.Conv2d(3, 8, 3, padding=1)
    x = torch.randn(512, 3, 9, 9)
    with torch.inference_mode():
        assert fusable(conv, x)
        torch.testing.assert_close(conv_relu(conv, x), torch.relu(conv(x)), rtol=0, atol=1e-6)
