"""Communication reach, masked attention, memory and the satellite paths (DESIGN §2.1)."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from sagmcs.config import load_config
from sagmcs.models import build_model, masked_attention
from sagmcs.models.blocks import compress_data

U = 7
CHAIN = load_config("tiny", [f"env.num_uavs={U}"])


def model_for(cfg=CHAIN, **overrides) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(replace(cfg.model, **overrides), cfg.env)


def chain_input(seed: int = 0) -> dict[str, torch.Tensor]:
    """One env whose graph is the chain 0 – 1 – 2 – … – U−1 (self loops included)."""
    g = torch.Generator().manual_seed(seed)
    env = CHAIN.env
    S, Ls = env.window, env.satellite_size
    hops = torch.arange(U)
    return dict(local=torch.rand(1, U, 3, S, S, generator=g),
                satellite=torch.rand(1, 3, Ls, Ls, generator=g) * 3,
                satellite_cell=torch.randint(0, Ls, (1, U, 2), generator=g),
                self=torch.rand(1, U, env.self_dim, generator=g),
                adjacency=((hops[:, None] - hops[None, :]).abs() <= 1)[None])


def perturb(inp: dict[str, torch.Tensor], uav: int) -> dict[str, torch.Tensor]:
    """The same input with every per-agent input of ``uav`` changed."""
    out = {k: v.clone() for k, v in inp.items()}
    out["local"][:, uav] = torch.rand_like(out["local"][:, uav]) * 4
    out["self"][:, uav] = -out["self"][:, uav] - 1
    out["satellite_cell"][:, uav] = (out["satellite_cell"][:, uav] + 3) % CHAIN.env.satellite_size
    return out


@pytest.mark.parametrize("overrides, reach", [
    (dict(), 2), (dict(gat_layers=1), 1), (dict(gat_layers=0), 0), (dict(recurrent=False), 2),
    (dict(shared_satellite=True), 2), (dict(kind="dgn"), 2), (dict(kind="dqn"), 0)])
def test_q_of_uav_0_sees_exactly_its_reach_in_hops(overrides, reach):
    model = model_for(**overrides)
    inp = chain_input()
    hidden = model.initial_hidden(1, U)
    q, _ = model(inp, hidden)
    for uav in range(U):
        q_changed, _ = model(perturb(inp, uav), hidden)
        if uav <= reach:
            assert not torch.equal(q[0, 0], q_changed[0, 0]), f"UAV {uav} at {uav} hops"
        else:
            assert torch.equal(q[0, 0], q_changed[0, 0]), f"UAV {uav} at {uav} hops"


def test_dropped_links_cut_the_reach():
    model = model_for()
    inp = chain_input()
    cut = dict(inp, adjacency=inp["adjacency"].clone())
    cut["adjacency"][0, 0, 1] = cut["adjacency"][0, 1, 0] = False
    q, _ = model(cut, None)
    q_changed, _ = model(perturb(cut, 1), None)
    assert torch.equal(q[0, 0], q_changed[0, 0])


def test_masked_attention_ignores_non_neighbours():
    g = torch.Generator().manual_seed(0)
    B, heads, d = 2, 3, 5
    q, k, v = (torch.randn(B, U, heads, d, generator=g) for _ in range(3))
    mask = torch.rand(B, U, U, generator=g) < 0.4
    mask[:, 0] = False                                         # agent 0 may attend to nobody
    mask[:, 1] = False
    mask[:, 1, 2] = True                                       # agent 1 only to agent 2
    out = masked_attention(q, k, v, mask)
    # Reference: a per-row softmax over the allowed entries only.
    for b in range(B):
        for i in range(U):
            allowed = mask[b, i].nonzero().flatten()
            if not len(allowed):
                assert not out[b, i].any()
                continue
            logits = torch.einsum("hd,jhd->hj", q[b, i], k[b, allowed]) / d ** 0.5
            expected = torch.einsum("hj,jhd->hd", logits.softmax(-1), v[b, allowed])
            torch.testing.assert_close(out[b, i], expected)
    torch.testing.assert_close(out[:, 1], v[:, 2])
    # Changing the keys and values of non-neighbours leaves the output exactly as it was.
    k2, v2 = k.clone(), v.clone()
    k2[:, 3], v2[:, 3] = 100.0, -100.0
    out2 = masked_attention(q, k2, v2, mask)
    unaffected = ~mask[:, :, 3]
    assert torch.equal(out[unaffected], out2[unaffected])
    assert not torch.equal(out[~unaffected], out2[~unaffected])


def test_gru_memory():
    model = model_for()
    inp = chain_input()
    h0 = model.initial_hidden(1, U)
    assert h0.shape == (1, U, CHAIN.model.hidden) and not h0.any()
    q0, h1 = model(inp, h0)
    q_none, h_none = model(inp, None)                          # None means the zero state
    assert torch.equal(q0, q_none) and torch.equal(h1, h_none)
    assert h1.any()
    q1, h2 = model(inp, h1)                                    # same observation, new memory
    assert not torch.equal(q0, q1) and not torch.equal(h1, h2)
    # The memory is per agent: agent 3's state does not reach agent 0 (GRU is after the GAT).
    h_other = h1.clone()
    h_other[:, 3] += 1.0
    q_other, _ = model(inp, h_other)
    assert torch.equal(q_other[:, 0], q1[:, 0]) and not torch.equal(q_other[:, 3], q1[:, 3])


def test_no_gru_ignores_hidden():
    model = model_for(recurrent=False)
    assert model.hidden_size == 0 and model.initial_hidden(1, U) is None
    q, hidden = model(chain_input(), torch.ones(1, U, 32))
    assert hidden is None and torch.equal(q, model(chain_input(), None)[0])


def grid_encoder_inputs(model, inp) -> list[torch.Tensor]:
    """The tensors fed to the global grid encoder during one forward."""
    seen = []
    handle = model.encoder.global_net.grid.register_forward_pre_hook(
        lambda module, args: seen.append(args[0].detach().clone()))
    model(inp, None)
    handle.remove()
    return seen


def test_per_agent_view_carries_the_minus_one_mark():
    inp = chain_input()
    inp["satellite_cell"][0, 1] = inp["satellite_cell"][0, 0]   # two UAVs in one block
    (views,) = grid_encoder_inputs(model_for(), inp)
    Ls = CHAIN.env.satellite_size
    assert views.shape == (U, 3, Ls, Ls)
    for uav in range(U):
        row, col = inp["satellite_cell"][0, uav]
        assert views[uav, 2, row, col] == -1.0
        assert (views[uav, 2] == -1).sum() == 1
        rest = views[uav, 2].clone()
        rest[row, col] = inp["satellite"][0, 2, row, col]
        assert torch.equal(rest, inp["satellite"][0, 2])
        assert torch.equal(views[uav, :2], compress_data(inp["satellite"], 1)[0, :2])


def test_shared_satellite_encodes_the_map_once_per_env():
    inp = chain_input()
    shared = model_for(shared_satellite=True)
    (maps,) = grid_encoder_inputs(shared, inp)
    assert torch.equal(maps, compress_data(inp["satellite"], 1))                 # (B, 3, Ls, Ls), no −1 mark
    q_shared, h_shared = shared(inp, None)
    q_agent, h_agent = model_for()(inp, None)
    assert q_shared.shape == q_agent.shape and h_shared.shape == h_agent.shape
    assert not torch.allclose(q_shared, q_agent)
    # The agent's own block still matters, through the learned cell embedding.
    moved = dict(inp, satellite_cell=inp["satellite_cell"].clone())
    moved["satellite_cell"][0, 0] = (moved["satellite_cell"][0, 0] + 1) % CHAIN.env.satellite_size
    assert not torch.equal(shared(moved, None)[0][0, 0], q_shared[0, 0])
