"""Checkpoints: written atomically (temp file, fsync, rename), loaded without running code
(``torch.load(weights_only=True)``), and refused with one line when they do not fit."""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sagmcs.config import Config, ConfigError, config_from_dict, load_config
from sagmcs.files import CheckpointError, atomic_write

FORMAT = "sagmcs-checkpoint-v1"
#: A weights-only policy file (``sagmcs export``): config, online network, α and a model card.
POLICY_FORMAT = "sagmcs-policy-v1"


def save_checkpoint(path: str | Path, cfg: Config, learner_state: dict[str, Any],
                    counters: dict[str, int], rng_state: dict[str, Any],
                    replay_ratio: dict[str, int] | None = None,
                    replay: dict[str, Any] | None = None) -> Path:
    """Writes a resumable checkpoint atomically: config, learner state, counters, RNG streams
    (``numpy``, ``torch`` and, for the serial trainer, ``actor``), the serial trainer's
    replay-ratio bookkeeping and the replay's contents (``replay``: a dict of
    ``CompactReplay.state_dict()``s, e.g. ``{"replay": …}`` or one per shard)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "config": cfg.to_dict(), "learner": learner_state,
               "counters": dict(counters), "rng": rng_state}
    if replay_ratio is not None:
        payload["replay_ratio"] = dict(replay_ratio)
    if replay is not None:
        payload["replay"] = replay
    atomic_write(path, lambda f: torch.save(payload, f))
    return path


def save_training_state(path: str | Path, cfg: Config, learner, counters: dict[str, int],
                        rng: np.random.Generator, more_rng: dict[str, Any] | None = None,
                        **extra) -> Path:
    """:func:`save_checkpoint` of a learner's training state: its ``state_dict``, the counters,
    its sampling RNG (``numpy``) and torch's RNG, and ``more_rng`` (the serial trainer's acting
    RNG); ``extra``: ``replay_ratio``, ``replay``. The serial trainer and the learner actor both
    write through here, and read back through :func:`restore_training_state`."""
    streams = {"numpy": rng.bit_generator.state, **(more_rng or {}),
               "torch": torch.get_rng_state()}
    return save_checkpoint(path, cfg, learner.state_dict(), counters, streams, **extra)


def restore_training_state(payload: dict[str, Any], learner,
                           rng: np.random.Generator) -> dict[str, int]:
    """Loads what :func:`save_training_state` wrote into ``learner``, ``rng`` and torch's RNG;
    returns the counters (the payload's other RNG streams are the caller's)."""
    learner.load_state_dict(payload["learner"])
    rng.bit_generator.state = payload["rng"]["numpy"]
    torch.set_rng_state(payload["rng"]["torch"])
    return dict(payload["counters"])


def load_checkpoint(path: str | Path, expect: Config | None = None) -> tuple[Config, dict[str, Any]]:
    """(config stored in the checkpoint, payload). With ``expect``, refuse a checkpoint whose
    model or observation shapes differ from that config's."""
    path = checkpoint_file(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint: no such file {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint: {path} is empty")
    if not zipfile.is_zipfile(path):      # torch.save's format; torch's own message is about mmap
        raise CheckpointError(f"checkpoint: {path} is truncated or corrupt, or not a checkpoint "
                              "(it is not the zip archive torch.save writes)")
    try:
        # memory-mapped: a checkpoint's replay is read only by a resume, not by evaluate
        payload = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:  # truncated zip, pickle errors, disallowed globals
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"checkpoint: {path} is truncated or corrupt ({reason[:120]})") from None
    if isinstance(payload, dict) and payload.get("format") == POLICY_FORMAT:
        payload = {**payload, "learner": {"model": payload["model"], "alpha": payload["alpha"]},
                   "counters": dict(payload.get("card", {}).get("counters", {}))}
    elif not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint: {path} is not a sagmcs checkpoint")
    try:
        stored = load_config(config_from_dict(payload["config"], stored=True))
    except (ConfigError, TypeError, KeyError) as exc:
        raise CheckpointError(f"checkpoint: {path} holds an invalid config ({exc})") from None
    if expect is not None:
        _check_compatible(path, stored, expect)
    return stored, payload


def policy_state(payload: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The network weights a loaded checkpoint flies as its policy: the averaged ones where the
    run averaged its policy (``learning.policy_average``), else the online network's."""
    learner = payload["learner"]
    return learner.get("policy", learner["model"])


def export_policy(source: str | Path, out: str | Path, card: dict[str, Any] | None = None,
                  shield: bool | None = None) -> Path:
    """Write the policy of checkpoint ``source`` as a weights-only file: the config, the policy's
    tensors (:func:`policy_state`), α and ``card`` (command, commit, evaluation …); no optimiser or replay
    state. Loadable wherever a checkpoint is (evaluate, compare, render). ``shield`` sets the
    exported config's ``model.action_shield`` (None: the checkpoint's)."""
    cfg, payload = load_checkpoint(source)
    cfg = with_shield(cfg, shield)
    learner = payload["learner"]
    alpha = learner.get("alpha", cfg.learning.alpha_init)
    return save_policy(out, cfg, policy_state(payload), float(alpha),
                       {"counters": dict(payload.get("counters", {})), **(card or {})})


def with_shield(cfg: Config, shield: bool | None) -> Config:
    """``cfg`` with ``model.action_shield = shield`` (unchanged for None)."""
    if shield is None:
        return cfg
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, action_shield=shield))


def save_policy(out: str | Path, cfg: Config, model_state: dict[str, torch.Tensor], alpha: float,
                card: dict[str, Any] | None = None) -> Path:
    """Write a weights-only policy file (the format of :func:`export_policy`), atomically."""
    policy = {"format": POLICY_FORMAT, "config": cfg.to_dict(),
              "model": {k: v.detach().clone().contiguous() for k, v in model_state.items()},
              "alpha": torch.as_tensor(float(alpha)), "card": dict(card or {})}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda f: torch.save(policy, f))
    return out


def checkpoint_episodes(path: str | Path) -> int | None:
    """The episodes counter of a checkpoint, read without loading its tensors (memory-mapped);
    None when it cannot be read (``load_checkpoint`` then gives the one-line reason)."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        return int(payload["counters"]["episodes"])
    except Exception:  # noqa: BLE001 - any unreadable checkpoint: the full load reports it
        return None


def checkpoint_file(path: str | Path) -> Path:
    """The file a checkpoint argument names: itself, or a run directory's ``latest.pt``."""
    path = Path(path)
    if path.is_dir():
        return latest_checkpoint(path) or path / "checkpoints" / "latest.pt"
    return path


def latest_checkpoint(directory: str | Path) -> Path | None:
    """``latest.pt`` of a run directory or of its ``checkpoints/`` folder."""
    for candidate in (Path(directory) / "checkpoints" / "latest.pt", Path(directory) / "latest.pt"):
        if candidate.is_file():
            return candidate
    return None


#: Model fields that change how a network's output is acted on, not its parameters.
ACTING_ONLY = ("action_shield",)


def _shape_fields(cfg: Config) -> dict[str, Any]:
    """What decides parameter shapes: the model config (but the action shield, which acts on
    the network's output) and the observation geometry."""
    env = cfg.env
    return {**{f"model.{k}": v for k, v in dataclasses.asdict(cfg.model).items()
               if k not in ACTING_ONLY},
            "env.num_stations": env.num_stations,
            # a derived property, named by what sets it
            "local window side [env.observation_radius × env.scale]": env.window,
            "env.satellite_size": env.satellite_size}


def _check_compatible(path: Path, stored: Config, expect: Config) -> None:
    a, b = _shape_fields(stored), _shape_fields(expect)
    diff = [k for k in a if a[k] != b[k]]
    if diff:
        k = diff[0]
        raise CheckpointError(f"checkpoint: {path} was made for a different model ({k} = {a[k]!r}, "
                              f"this config has {b[k]!r})")
