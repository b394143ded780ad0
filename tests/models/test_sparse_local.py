"""The local CNN on its active positions only computes what the dense layers compute: values and
gradients of every parameter, on real local windows and on windows built to reach every edge."""

import numpy as np
import pytest
import torch
from torch import nn

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.models import build_model, obs_to_torch, sparse_local
from sagmcs.models.blocks import GridEncoder, compress_data, local_convs
from tests.learning.test_learner import three_updates


def _encoder(side: int, seed: int = 0, second_channels: int = 32) -> GridEncoder:
    torch.manual_seed(seed)
    encoder = GridEncoder((3, side, side), local_convs(second_channels=second_channels), (24, 12))
    with torch.no_grad():             # some ReLU(b₁) above 0, some at 0: the background matters
        encoder.convs[0].bias.copy_(torch.linspace(-0.3, 0.3, encoder.convs[0].out_channels))
        encoder.convs[2].bias.copy_(torch.linspace(-0.2, 0.4, encoder.convs[2].out_channels))
    return encoder


def _values_and_grads(encoder: GridEncoder, x: torch.Tensor, sparse: bool, monkeypatch):
    monkeypatch.setattr(sparse_local, "ENABLED", sparse)
    encoder.zero_grad()
    y = encoder(x)
    (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
    return y.detach(), {name: p.grad.clone() for name, p in encoder.named_parameters()}


def _assert_same(encoder, x, monkeypatch):
    """Equal to float64 rounding in float64 (the same function), and close in float32."""
    for dtype, tolerance in ((torch.float64, 1e-9), (torch.float32, 1e-3)):
        encoder.to(dtype)
        dense, dense_grads = _values_and_grads(encoder, x.to(dtype), False, monkeypatch)
        sparse, sparse_grads = _values_and_grads(encoder, x.to(dtype), True, monkeypatch)
        assert sparse.dtype == dtype
        scale = dense.abs().max()
        torch.testing.assert_close(sparse / scale, dense / scale, rtol=0, atol=tolerance)
        for name, grad in dense_grads.items():
            scale = grad.abs().max().clamp(min=1e-12)
            torch.testing.assert_close(sparse_grads[name] / scale, grad / scale, rtol=0,
                                       atol=tolerance, msg=lambda m: f"{dtype} {name}: {m}")
    encoder.float()


def _windows(cfg_name: str, envs: int, steps: int = 15) -> torch.Tensor:
    cfg = load_config(cfg_name)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=envs, seed=1)
    obs, _ = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, *_ = env.step(rng.integers(0, 9, (envs, cfg.env.num_uavs)))
    return compress_data(torch.from_numpy(obs["local"]), 2).flatten(0, 1)


@pytest.fixture
def sparse_runs(monkeypatch) -> list[bool]:
    """One entry per call of the sparse path: whether it computed (not fell back)."""
    runs: list[bool] = []
    first_linear = sparse_local.first_linear

    def counted(*args):
        out = first_linear(*args)
        runs.append(out is not None)
        return out
    monkeypatch.setattr(sparse_local, "first_linear", counted)
    return runs


def test_real_paper_world_windows_give_the_dense_values_and_gradients(monkeypatch, sparse_runs):
    x = _windows("paper-cpu", envs=3)                     # 60 windows of 27 × 27
    _assert_same(_encoder(27), x, monkeypatch)
    assert sparse_runs and all(sparse_runs)


@pytest.mark.parametrize("side", [20, 27])
@pytest.mark.parametrize("second_channels", [16, 32])
def test_windows_reaching_every_edge_give_the_dense_values_and_gradients(side, second_channels,
                                                                         monkeypatch, sparse_runs):
    rng = np.random.default_rng(side)
    x = torch.zeros(64, 3, side, side)
    for n in range(64):                                   # a few cells each, edges and corners too
        for _ in range(4):
            i, j = rng.choice([0, 1, side - 2, side - 1, *range(side)], size=2)
            x[n, rng.integers(3), i, j] = float(rng.uniform(0.2, 2.0))
    x[0, :, 0, 0] = x[1, :, -1, -1] = x[2, 1, 0, :] = x[3, 2, :, -1] = 1.0
    x[4] = 0.0                                            # one window with nothing in it
    _assert_same(_encoder(side, second_channels=second_channels), x, monkeypatch)
    assert sparse_runs and all(sparse_runs)


def test_no_active_position_leaves_the_background_for_every_agent(monkeypatch, sparse_runs):
    encoder = _encoder(27)
    x = torch.zeros(40, 3, 27, 27)
    _assert_same(encoder, x, monkeypatch)
    assert sparse_runs and all(sparse_runs)
    out = sparse_local.first_linear(encoder.convs, encoder.fcs[0], x)
    assert out is not None and torch.equal(out, out[:1].expand_as(out))


def test_a_dense_window_falls_back_to_the_dense_layers(monkeypatch):
    encoder = _encoder(27)
    x = torch.rand(40, 3, 27, 27) + 0.1                   # every position active
    assert sparse_local.first_linear(encoder.convs, encoder.fcs[0], x) is None
    _assert_same(encoder, x, monkeypatch)


def test_convs_it_does_not_compute_take_the_dense_layers():
    x = torch.zeros(64, 3, 27, 27)
    assert sparse_local.applies(_encoder(27).convs, x)
    assert not sparse_local.applies(GridEncoder((3, 27, 27), local_convs(first_stride=2), (8,)).convs, x)
    assert not sparse_local.applies(GridEncoder((3, 27, 27), ((8, 1), (8, 2), (8, 1)), (8,)).convs, x)
    assert not sparse_local.applies(_encoder(27).convs, x.requires_grad_(True))
    assert not sparse_local.applies(_encoder(27).convs, x[:16])          # too few positions


def test_it_is_off_when_disabled_or_exporting(monkeypatch):
    x = torch.zeros(64, 3, 27, 27)
    monkeypatch.setattr(sparse_local, "ENABLED", False)
    assert not sparse_local.applies(_encoder(27).convs, x)
    monkeypatch.setattr(sparse_local, "ENABLED", True)
    monkeypatch.setattr(sparse_local, "exporting", lambda: True)
    assert not sparse_local.applies(_encoder(27).convs, x)


def test_under_bf16_autocast_it_stays_close_to_the_dense_layers(monkeypatch, sparse_runs):
    """Values of the encoder; gradients of the first Linear's output for a fixed upstream
    gradient (behind the later ReLUs one output crossing 0 in either precision moves a bias
    gradient by a whole upstream weight), both against float32 and as close as bf16 allows."""
    encoder = _encoder(27)
    x = _windows("paper-cpu", envs=2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        dense, _ = _values_and_grads(encoder, x, False, monkeypatch)
        sparse, _ = _values_and_grads(encoder, x, True, monkeypatch)
    assert sparse_runs and all(sparse_runs)
    assert sparse.dtype == dense.dtype == torch.bfloat16
    torch.testing.assert_close(sparse.float(), dense.float(), rtol=3e-2, atol=3e-2)

    upstream = torch.randn(x.shape[0], encoder.fcs[0].out_features,
                           generator=torch.Generator().manual_seed(0))

    def grads(bf16: bool) -> dict[str, torch.Tensor]:
        encoder.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = sparse_local.first_linear(encoder.convs, encoder.fcs[0], x)
            (out.float() * upstream).sum().backward()
        return {name: p.grad.clone() for name, p in encoder.named_parameters() if p.grad is not None}
    want, got = grads(False), grads(True)
    assert set(got) == set(want) and len(want) == 6        # both convs and the first Linear
    for name, grad in want.items():
        scale = grad.abs().max()
        torch.testing.assert_close(got[name] / scale, grad / scale, rtol=0, atol=5e-2,
                                   msg=lambda m: f"{name}: {m}")


def test_other_channel_counts_give_the_dense_values_and_gradients(monkeypatch, sparse_runs):
    torch.manual_seed(1)
    encoder = GridEncoder((4, 15, 15), ((5, 1), (7, 2)), (9,))
    x = torch.zeros(128, 4, 15, 15)
    x[::3, 3, 7, 7] = 1.0
    x[1::4, 0, 0, 14] = 0.5
    x[2::5, 2, 14, :3] = 2.0
    _assert_same(encoder, x, monkeypatch)
    assert sparse_runs and all(sparse_runs)


def test_float64_inputs_keep_their_precision(monkeypatch, sparse_runs):
    """Values that float32 cannot hold (1 + 1e-12, 1e-50) are computed as given."""
    encoder = _encoder(27).double()
    x = torch.zeros(40, 3, 27, 27, dtype=torch.float64)
    x[:, 1, 13, 13] = 1 + 1e-12
    x[::2, 0, 3, 20] = 1e-50                             # active, though float32 rounds it to 0
    monkeypatch.setattr(sparse_local, "ENABLED", False)
    dense = encoder(x)
    monkeypatch.setattr(sparse_local, "ENABLED", True)
    sparse = encoder(x)
    assert sparse_runs == [True]
    torch.testing.assert_close(sparse, dense, rtol=1e-13, atol=1e-15)
    assert sparse_local.active_share(x) > sparse_local.active_share(x.float())


def test_the_paper_cpu_model_gives_the_same_q_values(monkeypatch, sparse_runs):
    cfg = load_config("paper-cpu")
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.env)
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=2, seed=3)
    obs, info = env.reset()
    inp = obs_to_torch(obs, info["adjacency"])
    with torch.no_grad():
        monkeypatch.setattr(sparse_local, "ENABLED", False)
        dense, _ = model(inp, None)
        monkeypatch.setattr(sparse_local, "ENABLED", True)
        sparse, _ = model(inp, None)
    torch.testing.assert_close(sparse, dense, rtol=1e-5, atol=1e-5)
    assert sparse_runs == [True]


def test_learner_updates_are_the_same_with_the_sparse_local_cnn(monkeypatch, sparse_runs):
    cfg = load_config("tiny", ["learning.batch_size=32"])

    def updates(sparse: bool):
        monkeypatch.setattr(sparse_local, "ENABLED", sparse)
        return three_updates(cfg)

    dense, sparse = updates(False), updates(True)
    assert sparse_runs and all(sparse_runs)
    torch.testing.assert_close(sparse[0], dense[0], rtol=0, atol=1e-5)
    assert sparse[1] == pytest.approx(dense[1], rel=1e-5)


def test_a_second_backward_through_the_same_graph_is_refused():
    """The backward reuses the saved activations' memory: retain_graph would give wrong
    gradients the second time, so it raises instead."""
    encoder = _encoder(27)
    x = _windows("paper-cpu", envs=2)
    y = encoder(x).sum()
    y.backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="backward runs once"):
        y.backward()
