"""The exported ONNX acting network computes what the torch model computes, step after step with
its recurrent state carried, on swarm sizes it was not exported with; its card is in the file."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from sagmcs.deploy import INPUT_NAMES, ONNX_FORMAT, SIZE_FREE
from tests.deploy.deploy_helpers import PRETRAINED, require_deploy_extra, tiny_policy

#: The acting networks: ms-SDRGN (trained weights, the shipped small policy) and every baseline
#: kind on tiny (random weights). MAAC and DQN export in a few seconds more each: slow.
KINDS = ["small-ms-sdrgn", "dgn", pytest.param("maac", marks=pytest.mark.slow),
         pytest.param("dqn", marks=pytest.mark.slow)]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """kind → (config, torch model, .onnx path), each exported once."""
    require_deploy_extra()
    from sagmcs.deploy.onnx_export import export_onnx
    from sagmcs.models import build_model
    from sagmcs.train.checkpoint import load_checkpoint
    folder, cache = tmp_path_factory.mktemp("onnx"), {}

    def get(kind):
        if kind not in cache:
            if kind == "small-ms-sdrgn":
                source = PRETRAINED / "small-ms-sdrgn.pt"
                cfg, payload = load_checkpoint(source)
                model = build_model(cfg.model, cfg.env).eval()
                model.load_state_dict(payload["learner"]["model"])
            else:
                cfg, model, source = tiny_policy(folder / f"{kind}.pt", kind)
            path = export_onnx(source, folder / f"{kind}.onnx", {"note": "exported by a test"})
            cache[kind] = (cfg, model, path)
        return cache[kind]
    return get


def torch_against_onnx(cfg, model, path, num_envs: int, num_uavs: int, steps: int,
                       seed: int = 3) -> tuple[float, float]:
    """Plays ``steps`` steps of real episodes with the torch model's greedy actions, runs the
    ONNX file on every recorded observation with its own hidden state carried from its own
    outputs, and returns (max |Δq|, max |Δhidden|). A shielded policy's torch q is masked as
    its actor masks it (the file does it in its graph)."""
    from sagmcs.deploy.onnx_policy import OnnxPolicy
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.env.shield import allowed_actions, mask_blocked
    from sagmcs.models import obs_to_torch
    network = OnnxPolicy(path).network
    env = SagMcsEnv(replace(cfg.env, num_uavs=num_uavs), cfg.reward, num_envs=num_envs,
                    seed=seed)
    obs, info = env.reset()
    hidden = hidden_onnx = None
    worst_q = worst_h = 0.0
    for _ in range(steps):
        inp = obs_to_torch(obs, info["adjacency"])
        with torch.no_grad():
            q, hidden = model(inp, hidden)
        if cfg.model.action_shield:
            q = mask_blocked(q, allowed_actions(env.cfg, obs))
        q_onnx, hidden_onnx = network.run([inp[name].numpy() for name in INPUT_NAMES[:5]],
                                          hidden_onnx)
        assert q_onnx.shape == (num_envs, num_uavs, 17)
        worst_q = max(worst_q, float(np.abs(q_onnx - q.numpy()).max()))
        if hidden is not None:
            assert float(hidden.abs().max()) > 0      # the state is really carried
            worst_h = max(worst_h, float(np.abs(hidden_onnx - hidden.numpy()).max()))
        obs, _, _, _, info = env.step(q.argmax(-1).numpy())
    return worst_q, worst_h


@pytest.mark.parametrize("kind", KINDS)
def test_onnx_matches_torch_over_an_episode_with_the_hidden_state_carried(exported, kind):
    cfg, model, path = exported(kind)
    dq, dh = torch_against_onnx(cfg, model, path, num_envs=3, num_uavs=cfg.env.num_uavs,
                                steps=8)
    assert dq < 1e-4 and dh < 1e-4


@pytest.mark.parametrize("kind", ["small-ms-sdrgn", "dgn"])
def test_onnx_runs_a_swarm_size_it_was_not_exported_with(exported, kind):
    """More UAVs and envs than the config it was trained and exported with (small: 6 UAVs; at
    16 envs × 11 UAVs torch itself takes its fused conv and its permuted first-Linear paths,
    which the ONNX graph does not have), and one UAV alone."""
    cfg, model, path = exported(kind)
    for num_envs, num_uavs in ((16, cfg.env.num_uavs + 5), (1, 1)):
        dq, dh = torch_against_onnx(cfg, model, path, num_envs, num_uavs, steps=4)
        assert dq < 1e-4 and dh < 1e-4, (num_envs, num_uavs)


def test_the_card_config_and_alpha_are_in_the_onnx_metadata(exported):
    import onnx

    from sagmcs.deploy.onnx_policy import read_card
    cfg, _, path = exported("small-ms-sdrgn")
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}   # any ONNX reader
    assert meta["format"] == ONNX_FORMAT and meta["size_free"] == SIZE_FREE
    card = json.loads(meta["card"])
    shipped = json.loads((PRETRAINED / "small-ms-sdrgn.card.json").read_text())
    assert {k: card[k] for k in shipped} == shipped                 # the source's card, whole
    assert card["note"] == "exported by a test" and card["counters"]["episodes"] > 0
    read = read_card(path)                                           # through onnxruntime
    assert read["card"] == card and read["config"] == cfg.to_dict() and read["preset"] == "small"
    assert read["alpha"] == pytest.approx(float(torch.load(PRETRAINED / "small-ms-sdrgn.pt",
                                                           weights_only=True)["alpha"]))


def test_inputs_and_outputs_have_dynamic_env_and_uav_axes(exported):
    from sagmcs.deploy.onnx_policy import OnnxPolicy
    cfg, _, path = exported("small-ms-sdrgn")
    session = OnnxPolicy(path).session
    shapes = {v.name: v.shape for v in session.get_inputs() + session.get_outputs()}
    S, H = cfg.env.window, cfg.model.hidden
    assert shapes["local"] == ["num_envs", "num_uavs", 3, S, S]
    assert shapes["adjacency"] == ["num_envs", "num_uavs", "num_uavs"]
    assert shapes["hidden"] == shapes["hidden_out"] == ["num_envs", "num_uavs", H]
    assert shapes["q"] == ["num_envs", "num_uavs", 17]


def test_a_file_that_is_not_a_sagmcs_policy_is_refused_with_one_line(tmp_path):
    require_deploy_extra()
    import onnx
    from onnx import TensorProto, helper

    from sagmcs.deploy.onnx_export import OnnxError
    from sagmcs.deploy.onnx_policy import OnnxPolicy
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g", [x],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    # an opset and IR version every onnxruntime of the deploy extra loads (the newest onnx
    # writes a default opset that an older onnxruntime refuses)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8),
              tmp_path / "other.onnx")
    (tmp_path / "text.onnx").write_text("not a model")
    for name, message in (("other.onnx", "not a sagmcs policy"), ("text.onnx", "not a valid ONNX"),
                          ("missing.onnx", "no such file")):
        with pytest.raises(OnnxError, match=message) as info:
            OnnxPolicy(tmp_path / name)
        assert len(str(info.value).splitlines()) == 1


def test_a_shielded_export_masks_in_its_graph_exactly_what_the_shield_blocks(tmp_path):
    """model.action_shield: the exported graph computes the shield from its own inputs, so the
    file's q holds BLOCKED_Q exactly where :func:`allowed_actions` says no, and the torch
    model's values elsewhere (on a swarm size it was not exported with, too)."""
    require_deploy_extra()
    from sagmcs.deploy.onnx_export import export_onnx
    from sagmcs.deploy.onnx_policy import OnnxPolicy
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.env.shield import BLOCKED_Q, allowed_actions
    from sagmcs.models import obs_to_torch
    cfg, model, source = tiny_policy(tmp_path / "shielded.pt", overrides=("model.action_shield=true",))
    network = OnnxPolicy(export_onnx(source, tmp_path / "shielded.onnx")).network
    rng, blocked = np.random.default_rng(0), 0
    for num_uavs in (cfg.env.num_uavs, cfg.env.num_uavs + 3):
        env = SagMcsEnv(replace(cfg.env, num_uavs=num_uavs), cfg.reward, num_envs=16, seed=2)
        obs, info = env.reset()
        hidden = None
        for _ in range(cfg.env.episode_length - 1):
            inp = obs_to_torch(obs, info["adjacency"])
            with torch.no_grad():
                q, _ = model(inp, None)
            q_onnx, hidden = network.run([inp[name].numpy() for name in INPUT_NAMES[:5]], None)
            allowed = allowed_actions(cfg.env, obs)
            np.testing.assert_array_equal(q_onnx <= BLOCKED_Q, ~allowed)
            assert np.abs(q_onnx - q.numpy())[allowed].max() < 1e-4
            blocked += int((~allowed).sum())
            obs, _, _, _, info = env.step(rng.integers(0, 17, (16, num_uavs)))
    assert blocked > 50
