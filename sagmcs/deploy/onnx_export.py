"""``sagmcs export --format onnx``: the acting network of a checkpoint as one ONNX file.

Inputs are the model inputs of :mod:`sagmcs.models` (``local`` (E, U, 3, S, S), ``satellite``
(E, 3, Ls, Ls), ``satellite_cell`` (E, U, 2) int64, ``self`` (E, U, D), ``adjacency`` (E, U, U)
bool) plus, for a recurrent model, ``hidden`` (E, U, H); outputs are ``q`` (E, U, 17) (MAAC:
the actor's ``logits``) and, when recurrent, ``hidden_out`` (E, U, H), which the caller feeds
back as ``hidden`` at the next step (zeros at an episode's start). E and U are dynamic axes.
The config, α and the model card go into the file's ``metadata_props``.

Exporter: the dynamo-based one (``torch.onnx.export(..., dynamo=True)``, needs onnxscript). It
traces with symbolic sizes, so every reshape stays size-free, and says so when a size cannot be
(a ConstraintViolation rather than a silently baked constant). The TorchScript exporter
(``dynamo=False``) traces with concrete sizes and patches dynamic axes in afterwards: in torch
2.13 it is deprecated, and for these models it emits ``EyeLike`` on a bool tensor (the
attention's self loops) that onnxruntime has no kernel for. Under export, the models take their
plain paths (:func:`torch.compiler.is_exporting`): conv then ReLU instead of the fused oneDNN
kernel, and one layout of the first Linear after a conv stack; both give the same values.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from sagmcs.config import Config
from sagmcs.deploy import INPUT_NAMES, ONNX_FORMAT, SIZE_FREE, OnnxError, require  # noqa: F401
from sagmcs.env.shield import BLOCKED_Q, Dynamics, mask_blocked, safe_moves
from sagmcs.files import atomic_write
from sagmcs.train.checkpoint import load_checkpoint, policy_state, with_shield

#: Largest |Δ| between torch and onnxruntime, relative to max(1, |q|), that export accepts.
EXPORT_TOLERANCE = 1e-4


class ActingNetwork(nn.Module):
    """The acting forward pass with explicit tensor arguments: (q or logits, new hidden). With
    ``shield`` (the env's :class:`~sagmcs.env.shield.Dynamics`) the output's blocked actions
    are masked in the graph (:func:`~sagmcs.env.shield.safe_moves`)."""

    def __init__(self, model: nn.Module, shield: Dynamics | None = None):
        super().__init__()
        self.model = model.eval()
        self.recurrent = bool(getattr(model, "hidden_size", 0))
        self.shield = shield

    def forward(self, local: Tensor, satellite: Tensor, satellite_cell: Tensor, self_obs: Tensor,
                adjacency: Tensor, hidden: Tensor | None = None):
        inp = {"local": local, "satellite": satellite, "satellite_cell": satellite_cell,
               "self": self_obs, "adjacency": adjacency}
        out, new_hidden = self.model(inp, hidden)
        if self.shield is not None:
            out = mask_blocked(out, safe_moves(local, self_obs, self.shield))
        return (out, new_hidden) if self.recurrent else out


def acting_network(model: nn.Module, cfg: Config) -> ActingNetwork:
    """``model``'s :class:`ActingNetwork`, shielded when ``cfg.model.action_shield``."""
    return ActingNetwork(model, Dynamics.of(cfg.env) if cfg.model.action_shield else None)


def example_inputs(cfg: Config, steps: int = 1, num_envs: int = 2,
                   seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    """Model inputs of ``steps`` consecutive steps of real episodes (random actions), as numpy
    arrays in :data:`INPUT_NAMES` order, without ``hidden``."""
    from sagmcs.env.batched import SagMcsEnv
    from sagmcs.env.physics import NUM_ACTIONS
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=num_envs, seed=seed)
    obs, info = env.reset()
    rng, out = np.random.default_rng(seed), []
    for _ in range(steps):
        out.append(tuple(np.ascontiguousarray(obs[k], dtype=dtype) for k, dtype in (
            ("local", np.float32), ("satellite", np.float32), ("satellite_cell", np.int64),
            ("self", np.float32))) + (np.asarray(info["adjacency"], dtype=bool),))
        obs, _, _, _, info = env.step(rng.integers(0, NUM_ACTIONS, (num_envs, env.num_agents)))
    return out


def export_onnx(source: str | Path, out: str | Path, card: dict[str, Any] | None = None,
                shield: bool | None = None) -> Path:
    """Write the acting network of checkpoint ``source`` (a checkpoint, run directory or policy
    file) as an ONNX file at ``out``, with the config, α and model card (the source's card, its
    counters, then ``card``) in its metadata. The file is checked against torch on two steps
    of an episode before it is renamed into place; nothing is left at ``out`` on failure.
    ``shield`` sets the recorded ``model.action_shield`` (None: the checkpoint's); when it is
    on, the graph masks the blocked actions itself (:class:`ActingNetwork`)."""
    require("onnx", "onnxscript", "onnxruntime")
    from sagmcs.models import build_model
    cfg, payload = load_checkpoint(source)
    cfg = with_shield(cfg, shield)
    learner = payload["learner"]
    model = build_model(cfg.model, cfg.env)
    model.load_state_dict(policy_state(payload))
    full_card = {**dict(payload.get("card", {})), "counters": dict(payload.get("counters", {})),
                 **(card or {})}
    proto = onnx_model(model, cfg, float(learner.get("alpha", cfg.learning.alpha_init)),
                       full_card)
    data = proto.SerializeToString()
    check_against_torch(acting_network(model, cfg), data, cfg)
    return atomic_write(out, lambda f: f.write(data))


def onnx_model(model: nn.Module, cfg: Config, alpha: float, card: dict[str, Any]):
    """The ``onnx.ModelProto`` of ``model``'s acting network, with the metadata."""
    import onnx
    from torch.export import Dim
    wrapper = acting_network(model, cfg)
    # Example sizes: two different values >= 2, so that neither axis is specialised or merged.
    trace_cfg = cfg if cfg.env.num_uavs >= 3 else replace(cfg, env=replace(cfg.env, num_uavs=3))
    args = tuple(torch.from_numpy(a) for a in example_inputs(trace_cfg)[0])
    E, U = Dim("num_envs"), Dim("num_uavs")
    shapes: dict[str, Any] = {"local": {0: E, 1: U}, "satellite": {0: E},
                              "satellite_cell": {0: E, 1: U}, "self_obs": {0: E, 1: U},
                              "adjacency": {0: E, 1: U, 2: U}}
    names, outputs = list(INPUT_NAMES[:5]), ["logits" if cfg.model.kind == "maac" else "q"]
    if wrapper.recurrent:
        args += (torch.zeros(*args[3].shape[:2], model.hidden_size),)
        shapes["hidden"] = {0: E, 1: U}
        names.append("hidden")
        outputs.append("hidden_out")
    try:
        with _quiet(), torch.no_grad():
            program = torch.onnx.export(wrapper, args, dynamo=True, dynamic_shapes=shapes,
                                        input_names=names, output_names=outputs,
                                        external_data=False, verbose=False)
    except Exception as exc:  # noqa: BLE001 - torch.export / onnxscript errors: one line
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise OnnxError(f"onnx: the {cfg.model.kind} network did not export ({reason[:160]})") \
            from None
    proto = program.model_proto
    proto.producer_name, proto.doc_string = "sagmcs", __doc__.split("\n\n")[1].strip()
    meta = {"format": ONNX_FORMAT, "preset": cfg.preset, "model_kind": cfg.model.kind,
            "hidden_size": str(getattr(model, "hidden_size", 0)), "alpha": repr(float(alpha)),
            "config": json.dumps(cfg.to_dict()), "card": json.dumps(card, default=str),
            "inputs": ",".join(names), "outputs": ",".join(outputs), "size_free": SIZE_FREE}
    onnx.helper.set_model_props(proto, meta)
    onnx.checker.check_model(proto)
    return proto


@contextlib.contextmanager
def _quiet():
    """The exporter's progress lines (stdout), warnings and log records stay out of the CLI's
    output (stdout may be ``--json``)."""
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        log.setLevel(level)


def check_against_torch(wrapper: ActingNetwork, data: bytes, cfg: Config, steps: int = 2) -> float:
    """Largest |Δ| between torch and onnxruntime over ``steps`` steps of an episode (hidden
    state carried); refuses the file above :data:`EXPORT_TOLERANCE` relative to max(1, |q|)."""
    from sagmcs.deploy.onnx_policy import OnnxNetwork, session_for
    network = OnnxNetwork(session_for(data), getattr(wrapper.model, "hidden_size", 0))
    worst, hidden, hidden_ort = 0.0, None, None
    for arrays in example_inputs(cfg, steps=steps, num_envs=3):
        tensors = [torch.from_numpy(a) for a in arrays]
        with torch.no_grad():
            out = wrapper(*tensors, hidden) if wrapper.recurrent else wrapper(*tensors)
        q, hidden = out if wrapper.recurrent else (out, None)
        q_ort, hidden_ort = network.run(arrays, hidden_ort)
        if not np.array_equal(q_ort <= BLOCKED_Q, q.numpy() <= BLOCKED_Q):
            raise OnnxError("onnx: the exported action shield blocks other actions than torch's: "
                            "not written")
        kept = q.numpy() > BLOCKED_Q                   # the scale of the actions not blocked
        worst = max(worst, float(np.abs(q_ort - q.numpy())[kept].max()
                                 / max(1.0, float(np.abs(q.numpy()[kept]).max()))))
    if not worst <= EXPORT_TOLERANCE:
        raise OnnxError(f"onnx: the exported network differs from torch by {worst:.2g} "
                        f"(relative; at most {EXPORT_TOLERANCE:g} accepted): not written")
    return worst
