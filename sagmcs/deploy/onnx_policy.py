"""An exported ``.onnx`` policy run by onnxruntime, with no torch model built.

    cfg, payload = load_policy("policy.onnx")            # or a checkpoint / policy .pt file
    results = evaluate_loaded(cfg, payload, episodes=16, seed=2026)

:class:`OnnxNetwork` stands where :class:`sagmcs.learning.actor.NetworkActor` expects its torch
model (``hidden_size``, ``initial_hidden``, ``model(inp, hidden)``), so an ONNX policy acts
through the same actor as a checkpoint: the same action rule (argmax Q for DQN, DGN and -Soft;
a seeded sample of softmax(Q/α) for soft ms-SDRGN and of the actor's softmax for MAAC, as in
``evaluate``), the recurrent state carried from step to step and cleared by ``reset()`` at every
episode start. Torch only wraps the arrays; the network runs in onnxruntime.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sagmcs.config import Config, config_from_dict, load_config
from sagmcs.deploy import INPUT_NAMES, ONNX_FORMAT, OnnxError, is_onnx, require


def session_for(model: str | Path | bytes, threads: int | None = None):
    """An onnxruntime CPU session on ``threads`` intra-op threads (default: torch's count, which
    follows OMP_NUM_THREADS), one inter-op thread, no spinning between calls."""
    require("onnxruntime")
    import onnxruntime as ort
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads or torch.get_num_threads()
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.log_severity_level = 3
    source = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])


class OnnxNetwork:
    """The torch-model interface NetworkActor uses, backed by an onnxruntime session."""

    def __init__(self, session, hidden_size: int):
        self.session = session
        self.hidden_size = int(hidden_size)
        self.names = [i.name for i in session.get_inputs()]

    def eval(self) -> "OnnxNetwork":
        return self

    def initial_hidden(self, batch: int, num_uavs: int) -> torch.Tensor | None:
        if not self.hidden_size:
            return None
        return torch.zeros(batch, num_uavs, self.hidden_size)

    def run(self, arrays, hidden: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(q or logits, new hidden or None) from input arrays in :data:`INPUT_NAMES` order;
        ``hidden`` None is zeros."""
        feeds = dict(zip(INPUT_NAMES, arrays))
        if self.hidden_size:
            E, U = feeds["self"].shape[:2]
            feeds["hidden"] = (np.zeros((E, U, self.hidden_size), np.float32) if hidden is None
                               else np.ascontiguousarray(hidden, dtype=np.float32))
        outputs = self.session.run(None, {name: feeds[name] for name in self.names})
        return outputs[0], (outputs[1] if self.hidden_size else None)

    def __call__(self, inp: dict[str, torch.Tensor], hidden: torch.Tensor | None = None):
        q, new_hidden = self.run([inp[name].numpy() for name in INPUT_NAMES[:5]],
                                 None if hidden is None else hidden.numpy())
        return torch.from_numpy(q), None if new_hidden is None else torch.from_numpy(new_hidden)


class OnnxPolicy:
    """An opened ``.onnx`` policy: its session, config, α and model card (from the metadata)."""

    def __init__(self, path: str | Path, threads: int | None = None):
        path = Path(path)
        if not path.is_file():
            raise OnnxError(f"onnx: no such file {path}")
        require("onnxruntime")
        try:
            self.session = session_for(path, threads)
        except Exception as exc:  # noqa: BLE001 - onnxruntime's own errors: not a model
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise OnnxError(f"onnx: {path} is not a valid ONNX model ({reason[:120]})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("format") != ONNX_FORMAT:
            raise OnnxError(f"onnx: {path} is an ONNX model but not a sagmcs policy (no "
                            f"{ONNX_FORMAT} model card in its metadata)")
        try:
            self.config = load_config(config_from_dict(json.loads(meta["config"]), stored=True))
            self.card = json.loads(meta["card"])
            self.alpha = float(meta["alpha"])
            hidden_size = int(meta["hidden_size"])
        except (KeyError, TypeError, ValueError) as exc:
            raise OnnxError(f"onnx: {path} holds an invalid model card ({exc})") from None
        self.path, self.metadata = path, dict(meta)
        self.network = OnnxNetwork(self.session, hidden_size)


def read_card(path: str | Path) -> dict[str, Any]:
    """The metadata of an exported file: its card, config, α and the rest, parsed."""
    policy = OnnxPolicy(path, threads=1)
    return {**policy.metadata, "card": policy.card, "config": policy.config.to_dict(),
            "alpha": policy.alpha}


def load_policy(path: str | Path, expect: Config | None = None) -> tuple[Config, dict[str, Any]]:
    """(config, payload) of a checkpoint, run directory, policy ``.pt`` file or ``.onnx`` file,
    as :func:`sagmcs.train.checkpoint.load_checkpoint` gives them; an ONNX payload holds the
    opened policy under ``"onnx"``. With ``expect``, refuse a file made for other shapes."""
    from sagmcs.train.checkpoint import _check_compatible, load_checkpoint
    if not is_onnx(path):
        return load_checkpoint(path, expect)
    policy = OnnxPolicy(path)
    if expect is not None:
        _check_compatible(Path(path), policy.config, expect)
    return policy.config, {"onnx": policy, "learner": {"alpha": policy.alpha},
                           "counters": dict(policy.card.get("counters", {})), "card": policy.card}


def evaluate_loaded(cfg: Config, payload: dict[str, Any], episodes: int, seed: int,
                    dropout: float | None = None, recorder_factory=None,
                    on_step=None) -> dict[str, np.ndarray]:
    """Final metrics of the policy :func:`load_policy` gave, as ``evaluate`` computes them
    (:func:`sagmcs.train.builder.evaluate_network` for torch weights)."""
    learner = payload["learner"]
    alpha = float(learner.get("alpha", 0.1))
    if "onnx" not in payload:
        from sagmcs.train.builder import evaluate_network
        from sagmcs.train.checkpoint import policy_state
        return evaluate_network(cfg, policy_state(payload), alpha, episodes, seed, dropout=dropout,
                                recorder_factory=recorder_factory, on_step=on_step)
    from sagmcs.learning.actor import NetworkActor
    from sagmcs.rollout import evaluate_policy
    network = payload["onnx"].network

    def make_actor(env) -> NetworkActor:
        actor = NetworkActor(cfg, network, seed=seed, mode="eval")
        actor.alpha = alpha
        return actor

    return evaluate_policy(cfg, make_actor, episodes, seed=seed, dropout=dropout,
                           recorder_factory=recorder_factory, on_step=on_step)
