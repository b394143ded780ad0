"""What the deploy tests (here and in tests/cli) share: the deploy extra (skipped without it,
required under CI) and small policy files."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest
import torch

PRETRAINED = Path(__file__).resolve().parents[2] / "pretrained"


def require_deploy_extra() -> None:
    """Skip without onnx, onnxscript and onnxruntime (``pip install 'sagmcs[deploy]'``); under CI
    (``CI=true``, where ``make test`` installs them) their absence fails the test."""
    missing = [m for m in ("onnx", "onnxscript", "onnxruntime") if importlib.util.find_spec(m) is None]
    if not missing:
        return
    message = f"the deploy extra is not installed (missing {', '.join(missing)})"
    if os.environ.get("CI") == "true":
        pytest.fail(f"{message}; under CI (CI=true) it is required", pytrace=False)
    pytest.skip(message)


def tiny_policy(path: Path, kind: str = "ms_sdrgn", seed: int = 1, card: dict | None = None,
                overrides: tuple[str, ...] = ()):
    """A weights-only policy file of a randomly initialised ``kind`` network on ``tiny``:
    (config, eval-mode model, path)."""
    from sagmcs.config import load_config
    from sagmcs.models import build_model
    from sagmcs.train.checkpoint import save_policy
    cfg = load_config("tiny", [f"model.kind={kind}", *overrides])
    torch.manual_seed(seed)
    model = build_model(cfg.model, cfg.env).eval()
    save_policy(path, cfg, model.state_dict(), 0.05, card or {"name": f"tiny-{kind}"})
    return cfg, model, path
