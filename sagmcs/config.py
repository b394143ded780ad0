"""One config tree of frozen dataclasses, validated once at the boundary.

    cfg = load_config("small", overrides=["env.num_uavs=6", "env.comm_dropout=0.2"])
    env = make_env(cfg.env, num_envs=8)          # each component gets only its subtree

Distances (radii, speeds, obstacle sizes) are given at scale 1 and multiplied by
``env.scale`` (DESIGN §1.1); the ``EnvConfig`` properties return the scaled values.
Every problem is raised as :class:`ConfigError` with one line that names the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping


class ConfigError(ValueError):
    """A config value or key is invalid; the message names the field and the allowed range."""


@dataclass(frozen=True)
class EnergyConfig:
    """Rotor power model P_T(v) and per-step energy e(v) = e0 + η_e·P_T(v) (DESIGN §1.3)."""

    drag_coefficient: float = 1.0
    """C_D."""
    front_area: float = 0.2
    """A in m²."""
    air_density: float = 1.225
    """ρ in kg/m³."""
    weight: float = 8.4
    """W in N."""
    width: float = 0.5
    """b in m."""
    hover_speed: float = 1.0
    """v_h in m/s: hovering is flight at v_h."""
    e0: float = 0.5
    """Base energy per step; η_e is set so hovering costs exactly e0 + hover_extra."""
    hover_extra: float = 0.5
    """η_e·P_T(v_h): the power part of hovering's cost."""


@dataclass(frozen=True)
class EnvConfig:
    """The SAG-MCS world (DESIGN §1). Lengths are in cells at scale 1."""

    num_uavs: int = 20
    """U, UAVs sharing one policy."""
    num_pois: int = 120
    """K, points of interest (persistent)."""
    num_stations: int = 3
    """C, charging stations; station c sits near cluster c mod num_clusters."""
    num_clusters: int = 3
    """PoI cluster centres."""
    num_disc_obstacles: int = 20
    """Round obstacles."""
    num_rect_obstacles: int = 30
    """Axis-aligned rectangular obstacles."""
    scale: float = 1.0
    """Scale factor s: map side 200·s, radii, speeds and obstacle sizes ×s (Table 2)."""
    base_map_size: int = 200
    """Map side L at scale 1, in cells."""
    coverage_radius: float = 10.0
    """R_cov at scale 1."""
    observation_radius: float = 13.0
    """R_obs at scale 1 (rounded after scaling); local window side is 2·R_obs+1."""
    comm_radius: float = 18.0
    """R_comm at scale 1."""
    charge_radius: float = 5.0
    """R_charge at scale 1: within it a UAV is charging."""
    satellite_size: int = 40
    """L_sat, the satellite map side in blocks."""
    satellite_period: int = 5
    """n: the satellite snapshot refreshes at t = 0, n, 2n, …"""
    comm_dropout: float = 0.5
    """Probability that each undirected link drops, independently every step."""
    episode_length: int = 100
    """T: steps per episode; the end is a truncation."""
    battery_capacity: float = 40.0
    """E_cap in energy units (hovering costs 1 per step)."""
    a_max: float = 2.0
    """Full-thrust acceleration at scale 1, cells/step²."""
    v_max: float = 4.0
    """Speed limit at scale 1, cells/step (10 m/s)."""
    drag: float = 0.5
    """k_drag: fraction of velocity lost per step."""
    cluster_sigma: float = 0.1
    """PoI spread around a cluster centre, fraction of L."""
    station_sigma: float = 0.05
    """Station spread around its cluster centre, fraction of L."""
    cluster_min_separation: float = 0.25
    """Minimum distance between cluster centres, fraction of L."""
    disc_radius_range: tuple[float, float] = (2.5, 5.0)
    """Round obstacle radius range at scale 1."""
    rect_side_range: tuple[float, float] = (5.0, 10.0)
    """Rectangle side range at scale 1."""
    poi_data_range: tuple[float, float] = (1.0, 5.0)
    """d(k) ~ U[lo, hi] before rescaling to Σd = 3K."""
    energy: EnergyConfig = field(default_factory=EnergyConfig)
    """Rotor power and energy-per-step model."""

    @property
    def map_size(self) -> int:
        return int(math.floor(self.base_map_size * self.scale + 0.5))

    @property
    def r_cov(self) -> float:
        return self.coverage_radius * self.scale

    @property
    def r_obs(self) -> int:
        return int(math.floor(self.observation_radius * self.scale + 0.5))

    @property
    def r_comm(self) -> float:
        return self.comm_radius * self.scale

    @property
    def r_charge(self) -> float:
        return self.charge_radius * self.scale

    @property
    def accel(self) -> float:
        return self.a_max * self.scale

    @property
    def speed_limit(self) -> float:
        return self.v_max * self.scale

    @property
    def meters_per_cell(self) -> float:
        return 2.5 / self.scale

    @property
    def window(self) -> int:
        return 2 * self.r_obs + 1

    @property
    def self_dim(self) -> int:
        return 5 + 2 * self.num_stations


@dataclass(frozen=True)
class RewardConfig:
    """Heuristic reward coefficients (DESIGN §1.6)."""

    eta_self: float = 0.4
    """η1: weight of data covered by this UAV alone."""
    eta_swarm: float = 0.04
    """η2: weight of data covered by one-hop neighbours (divided by their count)."""
    no_cover_penalty: float = -1.0
    """r_self when the UAV covers nothing."""
    charge_bonus: float = 2.0
    """Added to r_charge while charging."""
    collision_penalty: float = 1.0
    """p_u subtracted on a collision."""
    drained_penalty: float = 1.0
    """Extra punishment per step with an empty battery."""


@dataclass(frozen=True)
class ModelConfig:
    """Policy network (DESIGN §2). Used by the learning issue."""

    kind: str = "ms_sdrgn"
    """One of ms_sdrgn, dqn, dgn, maac."""
    hidden: int = 256
    """Width of the GAT output and GRU state."""
    heads: int = 4
    """Attention heads."""
    head_dim: int = 64
    """Width per head."""
    gat_layers: int = 2
    """Graph-attention layers (0, 1 or 2)."""
    multiscale: bool = True
    """CNN encoders; False = MLP on the flattened window (the -ms ablation)."""
    recurrent: bool = True
    """GRU memory; False = Linear+ReLU (the -GRU ablation)."""
    soft: bool = True
    """Soft-Q with a learned temperature; False = DQN loss and ε-greedy (-Soft)."""
    shared_satellite: bool = False
    """Encode the satellite map once per env instead of once per agent (DESIGN §2.2)."""


@dataclass(frozen=True)
class LearningConfig:
    """Optimisation (DESIGN §3)."""

    gamma: float = 0.99
    """Discount."""
    lr: float = 1e-4
    """Adam learning rate."""
    batch_size: int = 256
    """Joint transitions (one env step, all agents) per update."""
    updates_per_episode: int = 4
    """Learner updates per collected episode."""
    target_update_interval: int = 20
    """Hard target copy every this many updates."""
    episodes: int = 50_000
    """Training length in episodes."""
    alpha_init: float = 0.1
    """Initial temperature α."""
    alpha_lr: float = 1e-4
    """Temperature Adam learning rate."""
    target_entropy_fraction: float = 0.3
    """p_α: target entropy = p_α·log 17."""
    epsilon_start: float = 0.9
    """Initial exploration ε."""
    epsilon_end: float = 0.05
    """Final ε for the deterministic variants."""
    epsilon_decay_fraction: float = 0.6
    """Fraction of training over which ε decays."""
    seed: int = 0
    """Training seed."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this in the loss (targets keep a CPU-friendly magnitude)."""
    precision: str = "fp32"
    """Learner arithmetic: fp32 (the reference) or bf16 (CPU autocast for the networks)."""


@dataclass(frozen=True)
class ReplayConfig:
    """Replay storage (DESIGN §4.3)."""

    capacity: int = 25_000
    """Env steps held."""
    min_size: int = 1_000
    """Env steps before learning starts."""
    samples_per_insert: float = 10.0
    """Rate limiter target."""
    max_bytes: int = 2 * 1024**3
    """Byte budget across shards."""


@dataclass(frozen=True)
class ServicesConfig:
    """Distributed service layout (DESIGN §4)."""

    num_actors: int = 2
    """Rollout actors."""
    envs_per_actor: int = 4
    """Batched envs per actor."""
    num_shards: int = 2
    """Replay shards."""
    metrics_port: int = 9100
    """Prometheus endpoint port."""
    grpc_port: int = 50051
    """gRPC API port."""
    bind_host: str = "127.0.0.1"
    """Interface the endpoints bind."""


@dataclass(frozen=True)
class EvalConfig:
    """Periodic evaluation."""

    episodes: int = 8
    """Episodes per evaluation."""
    interval_updates: int = 200
    """Evaluate every this many learner updates."""
    seed: int = 12345
    """Fixed evaluation seed."""


@dataclass(frozen=True)
class Config:
    """The whole tree. ``preset`` records where it came from."""

    preset: str = "paper"
    env: EnvConfig = field(default_factory=EnvConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    learning: LearningConfig = field(default_factory=LearningConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    services: ServicesConfig = field(default_factory=ServicesConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# -------------------------------------------------------------------------------------- presets

def _preset_overrides() -> dict[str, dict[str, dict[str, Any]]]:
    return {
        "paper": {},
        "small": {
            "env": dict(num_uavs=6, num_pois=48, scale=0.5, num_disc_obstacles=8,
                        num_rect_obstacles=12, satellite_size=20, battery_capacity=40.0),
            "model": dict(hidden=128, head_dim=32),
            "learning": dict(batch_size=64, episodes=3000, lr=3e-4, alpha_lr=3e-4, gamma=0.95,
                             reward_scale=0.1),
            "replay": dict(capacity=20_000, min_size=500),
            "eval": dict(episodes=8, interval_updates=200),
        },
        "tiny": {
            # A zoomed-out world for tests: radii at scale 1 are enlarged so that at s = 0.3 a UAV
            # sees PoIs beyond its coverage disc (R_obs 9, R_cov 4), and the battery outlasts an
            # episode, so a few minutes of learning on 2 cores give a clear signal.
            "env": dict(num_uavs=4, num_pois=24, scale=0.3, num_disc_obstacles=3,
                        num_rect_obstacles=4, satellite_size=12, episode_length=40,
                        coverage_radius=13.4, observation_radius=30.0, comm_radius=40.0,
                        charge_radius=10.0, battery_capacity=60.0),
            "model": dict(hidden=32, heads=2, head_dim=16),
            "learning": dict(batch_size=32, episodes=160, lr=1e-3, alpha_lr=1e-3, gamma=0.9,
                             updates_per_episode=8, reward_scale=0.1),
            "replay": dict(capacity=4_000, min_size=200),
            "services": dict(envs_per_actor=2),
            "eval": dict(episodes=4, interval_updates=50),
        },
    }


PRESETS = tuple(_preset_overrides())


def preset(name: str) -> Config:
    """A complete, validated config for ``paper``, ``small`` or ``tiny``."""
    table = _preset_overrides()
    if name not in table:
        raise ConfigError(f"preset: unknown preset {name!r}; choose one of {', '.join(table)}")
    cfg = Config(preset=name)
    for section, values in table[name].items():
        cfg = replace(cfg, **{section: replace(getattr(cfg, section), **values)})
    validate(cfg)
    return cfg


# -------------------------------------------------------------------------------------- loading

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
            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
    except Exception as exc:  # parse errors of either format
        raise ConfigError(f"config: cannot parse {path}: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"config: {path} must hold a mapping at the top level")
    return config_from_dict(data)


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """A Config from a (possibly partial) mapping such as ``Config.to_dict()`` or a parsed file:
    the named preset (default paper) with the mapping's fields merged over it."""
    data = dict(data)
    data.pop("config_hash", None)
    name = str(data.pop("preset", "paper"))
    return replace(_merge(preset(name), data, prefix=""), preset=name)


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


def _coerce(path: str, hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{path}: expected true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{path}: expected a pair [low, high] of numbers, got {value!r}")
        return (float(value[0]), float(value[1]))
    return value


# -------------------------------------------------------------------------------------- validation

def _check(ok: bool, path: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"{path}: {message}")


def _positive_int(section: Any, prefix: str, name: str, minimum: int = 1) -> None:
    value = getattr(section, name)
    _check(value >= minimum, f"{prefix}.{name}", f"must be an integer >= {minimum}, got {value}")


def _positive(section: Any, prefix: str, name: str, strict: bool = True) -> None:
    value = getattr(section, name)
    ok = math.isfinite(value) and (value > 0 if strict else value >= 0)
    _check(ok, f"{prefix}.{name}", f"must be {'> 0' if strict else '>= 0'}, got {value}")


def _fraction(section: Any, prefix: str, name: str) -> None:
    value = getattr(section, name)
    _check(0.0 <= value <= 1.0, f"{prefix}.{name}", f"must be a probability in [0, 1], got {value}")


def _range(section: Any, prefix: str, name: str) -> None:
    lo, hi = getattr(section, name)
    _check(0 < lo <= hi, f"{prefix}.{name}", f"must be a range 0 < low <= high, got [{lo}, {hi}]")


def validate(cfg: Config) -> None:
    """Raise ConfigError naming the first invalid field."""
    env = cfg.env
    for name in ("num_uavs", "num_pois", "num_stations", "num_clusters", "base_map_size",
                 "satellite_size", "satellite_period", "episode_length"):
        _positive_int(env, "env", name)
    for name in ("num_disc_obstacles", "num_rect_obstacles"):
        _positive_int(env, "env", name, minimum=0)
    for name in ("scale", "coverage_radius", "observation_radius", "comm_radius", "charge_radius",
                 "battery_capacity", "a_max", "v_max", "cluster_sigma", "station_sigma"):
        _positive(env, "env", name)
    _positive(env, "env", "cluster_min_separation", strict=False)
    _fraction(env, "env", "comm_dropout")
    _check(0.0 <= env.drag < 1.0, "env.drag", f"must be in [0, 1), got {env.drag}")
    for name in ("disc_radius_range", "rect_side_range", "poi_data_range"):
        _range(env, "env", name)
    _check(env.map_size >= 8, "env.scale", f"gives a map of {env.map_size} cells; need >= 8 "
           f"(scale >= {8 / env.base_map_size:.3f})")
    _check(env.r_obs >= 1, "env.observation_radius",
           f"scaled radius rounds to {env.r_obs}; need >= 1")
    _check(env.r_cov <= env.r_obs, "env.coverage_radius",
           f"R_cov ({env.r_cov:g} cells) must not exceed R_obs ({env.r_obs} cells); allowed "
           f"range at scale {env.scale:g}: (0, {env.r_obs / env.scale:g}]")
    _check(env.satellite_size <= env.map_size, "env.satellite_size",
           f"must be <= the map size {env.map_size}, got {env.satellite_size}")
    start_cells = int(0.8 * env.map_size) ** 2
    _check(env.num_uavs <= start_cells, "env.num_uavs",
           f"{env.num_uavs} UAVs need distinct free start cells but the start region has at most "
           f"{start_cells}")
    _check(env.cluster_min_separation * math.sqrt(max(env.num_clusters - 1, 0)) <= 0.7 * 1.5,
           "env.cluster_min_separation",
           f"{env.cluster_min_separation} is too large for {env.num_clusters} clusters in "
           "[0.15L, 0.85L]^2")

    for name in ("eta_self", "eta_swarm", "charge_bonus", "collision_penalty", "drained_penalty"):
        _positive(cfg.reward, "reward", name, strict=False)

    for name in ("drag_coefficient", "front_area", "air_density", "weight", "width",
                 "hover_speed", "hover_extra"):
        _positive(env.energy, "env.energy", name)
    _positive(env.energy, "env.energy", "e0", strict=False)

    m = cfg.model
    kinds = ("ms_sdrgn", "dqn", "dgn", "maac")
    _check(m.kind in kinds, "model.kind", f"must be one of {', '.join(kinds)}, got {m.kind!r}")
    for name in ("hidden", "heads", "head_dim"):
        _positive_int(m, "model", name)
    _check(m.gat_layers in (0, 1, 2), "model.gat_layers", f"must be 0, 1 or 2, got {m.gat_layers}")

    ln = cfg.learning
    _check(0.0 <= ln.gamma <= 1.0, "learning.gamma", f"must be in [0, 1], got {ln.gamma}")
    for name in ("lr", "alpha_lr", "alpha_init", "reward_scale"):
        _positive(ln, "learning", name)
    for name in ("batch_size", "updates_per_episode", "target_update_interval", "episodes"):
        _positive_int(ln, "learning", name)
    _check(ln.precision in ("fp32", "bf16"), "learning.precision",
           f"must be fp32 or bf16, got {ln.precision!r}")
    for name in ("target_entropy_fraction", "epsilon_start", "epsilon_end", "epsilon_decay_fraction"):
        _fraction(ln, "learning", name)

    rp = cfg.replay
    _positive_int(rp, "replay", "capacity")
    _positive_int(rp, "replay", "min_size", minimum=0)
    _check(rp.min_size <= rp.capacity, "replay.min_size",
           f"must be <= replay.capacity ({rp.capacity}), got {rp.min_size}")
    _positive(rp, "replay", "samples_per_insert")
    _positive_int(rp, "replay", "max_bytes")

    sv = cfg.services
    for name in ("num_actors", "envs_per_actor", "num_shards"):
        _positive_int(sv, "services", name)
    for name in ("metrics_port", "grpc_port"):
        port = getattr(sv, name)
        _check(0 <= port <= 65535, f"services.{name}", f"must be a port in [0, 65535], got {port}")

    _positive_int(cfg.eval, "eval", "episodes")
    _positive_int(cfg.eval, "eval", "interval_updates")


def config_hash(cfg: Config) -> str:
    import hashlib
    blob = json.dumps(cfg.to_dict(), sort_keys=True, default=list).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


__all__ = ["Config", "ConfigError", "EnvConfig", "RewardConfig", "EnergyConfig", "ModelConfig",
           "LearningConfig", "ReplayConfig", "ServicesConfig", "EvalConfig", "PRESETS", "preset",
           "load_config", "config_from_dict", "validate", "config_hash"]
