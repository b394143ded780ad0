"""Loading: presets, YAML/JSON files and ``key.path=value`` overrides, validated once."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import typing
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, Mapping

from sagmcs.config.presets import PRESETS, preset
from sagmcs.config.schema import Config, ConfigError
from sagmcs.config.validation import validate


def load_config(source: str | Path | Config | None = "paper",
                overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Build a validated Config from a preset name, a YAML/JSON file or a Config, plus
    ``key.path=value`` overrides. A file may name ``preset:`` and override any subset."""
    if isinstance(source, Config):
        cfg = source
    elif source is None:
        cfg = preset("paper")
    elif str(source) in PRESETS:
        cfg = preset(str(source))
    else:
        cfg = _from_file(Path(source))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key.path=value")
        key, raw = item.split("=", 1)
        if key.strip() == "preset":            # a label of the values, not one of them
            raise ConfigError(f"--set {item!r}: choose the preset with --preset (or a config "
                              "file's preset:), not --set")
        cfg = _set_path(cfg, key.strip(), _parse_scalar(raw.strip()))
    validate(cfg)
    return cfg


def _from_file(path: Path) -> Config:
    if not path.is_file():
        raise ConfigError(f"config: {path} is neither a preset ({', '.join(PRESETS)}) nor a file")
    text = path.read_text()
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml
            data = yaml.safe_load(text)
            if data is None:                   # an empty file: not silently the paper preset
                raise ConfigError(f"config: {path} is empty; name a preset: and the fields "
                                  "to change")
        else:
            data = json.loads(text)
    except ConfigError:
        raise
    except Exception as exc:  # parse errors of either format
        raise ConfigError(f"config: cannot parse {path}: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"config: {path} must hold a mapping at the top level")
    return config_from_dict(data)


def config_from_dict(data: Mapping[str, Any], stored: bool = False) -> Config:
    """A Config from a (possibly partial) mapping such as ``Config.to_dict()`` or a parsed file:
    the named preset (default paper) with the mapping's fields merged over it.

    ``stored=True`` is for a complete config written by an earlier version (a checkpoint's): its
    fields are merged over the schema defaults instead, so a field added since then takes its
    default (every new option is off by default) rather than a preset's later choice."""
    data = dict(data)
    data.pop("config_hash", None)
    name = str(data.pop("preset", "paper"))
    if isinstance(data.get("learning"), Mapping) and "updates_per_episode" in data["learning"]:
        data = _replay_ratio_from_updates(data, name)
    base = Config(preset=name) if stored else preset(name)
    return replace(_merge(base, data, prefix=""), preset=name)


def _replay_ratio_from_updates(data: dict[str, Any], name: str) -> dict[str, Any]:
    """A config of before replay.samples_per_insert became the one replay-ratio knob: its
    learning.updates_per_episode (what the serial trainer obeyed) becomes the equivalent
    samples_per_insert = updates × batch_size / episode_length."""
    learning = dict(data["learning"])
    updates = learning.pop("updates_per_episode")
    base = preset(name) if name in PRESETS else Config()
    batch = learning.get("batch_size", base.learning.batch_size)
    length = dict(data.get("env") or {}).get("episode_length", base.env.episode_length)
    replay = {**dict(data.get("replay") or {}), "samples_per_insert": updates * batch / length}
    return {**data, "learning": learning, "replay": replay}


def _merge(obj: Any, data: Mapping[str, Any], prefix: str) -> Any:
    known = [f.name for f in fields(obj)]
    changes = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if key not in known:
            raise ConfigError(f"{path}: unknown key; known keys: {', '.join(known)}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{path}: expected a mapping of {type(current).__name__} fields")
            changes[key] = _merge(current, value, prefix=path + ".")
        else:
            changes[key] = _coerce(path, typing.get_type_hints(type(obj))[key], value)
    return replace(obj, **changes)


def _set_path(cfg: Config, key: str, value: Any) -> Config:
    parts = key.split(".")
    nested: Any = value
    for part in reversed(parts[1:]):
        nested = {part: nested}
    return _merge(cfg, {parts[0]: nested}, prefix="")


def _parse_scalar(raw: str) -> Any:
    import yaml
    try:
        return yaml.safe_load(raw)
    except Exception:
        return raw


#: 3e-3 and 1E5: YAML 1.1 reads exponent notation without a dot as a string.
_EXPONENT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")


def _coerce(path: str, hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if hint in (int, float) and isinstance(value, str) and _EXPONENT.fullmatch(value.strip()):
        value = float(value)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{path}: expected true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                isinstance(value, float) and not value.is_integer()):   # also nan and ±inf
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        if not _finite(value):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and _finite(v)
                for v in value):
            raise ConfigError(f"{path}: expected a pair [low, high] of numbers, got {value!r}")
        return (float(value[0]), float(value[1]))
    return value


def _finite(value: int | float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:      # an int too large for a float
        return False


def with_episodes(cfg: Config, episodes: int | None) -> Config:
    """``cfg`` with ``learning.episodes`` set (a command's ``--episodes``; None: unchanged)."""
    if episodes is None:
        return cfg
    if episodes < 1:
        raise ConfigError(f"--episodes: expected an integer >= 1, got {episodes}")
    return replace(cfg, learning=replace(cfg.learning, episodes=int(episodes)))


def config_hash(cfg: Config) -> str:
    blob = json.dumps(cfg.to_dict(), sort_keys=True, default=list).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
