"""The config tree: frozen dataclasses with a docstring per field (DESIGN §1.1, §2, §3, §4)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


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
    energy_factor: str = "all"
    """Where eq. 21's 1/e applies: ``all`` (as written) or ``positive`` (only to a positive live
    reward, so searching for PoIs costs no more than hovering in empty space)."""
    battery_potential: float = 0.0
    """w_b of the potential Φ_b = −w_b·(1 − φ) for shaping (0 = off, as the paper); see
    :func:`sagmcs.env.reward.shaping_potential`."""
    station_potential: float = 0.0
    """w_s of the potential Φ_s = −w_s·need(φ)·θ, θ the normalised distance to the nearest
    station, need(φ) = clip(1 − φ/need_threshold, 0, 1) (0 = off)."""
    need_threshold: float = 0.5
    """Battery φ below which Φ_s starts to pull a UAV toward a station."""
    shaping_discount: float = 0.99
    """γ of the shaping term F = γ·Φ(s') − Φ(s); must equal learning.gamma when shaping is on, so
    the shaped task keeps the optimal policy of the unshaped one (Ng et al. 1999)."""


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
    local_first_stride: int = 1
    """Stride of the local window CNN's first conv (ms-SDRGN): 1 = the paper's; 2 keeps every
    window cell in some 3×3 kernel's reach and quarters the CNN's activations and FLOPs, the
    largest part of a learner update at scale 1 (1.84× paper-cpu's updates/s), but learned far
    less there in the same episodes (docs/results.md)."""
    local_second_channels: int = 32
    """Output channels of the local window CNN's second conv (ms-SDRGN): 32 = the paper's; 16
    halves that conv and the first Linear after it, which takes a `paper-cpu` update from 28.4 to
    19.7 GFLOP."""
    recurrent: bool = True
    """GRU memory; False = Linear+ReLU (the -GRU ablation)."""
    soft: bool = True
    """Soft-Q with a learned temperature; False = DQN loss and ε-greedy (-Soft)."""
    shared_satellite: bool = False
    """Encode the satellite map once per env instead of once per agent (DESIGN §2.2)."""
    battery_gated_self: bool = False
    """Also feed (1 − φ)·self to the self encoder, so that values depending on battery need ×
    station direction are linear in its input (off = the paper's encoder)."""
    station_features: bool = False
    """Also feed the self encoder the nearest station's unit direction, distance and need ×
    direction, computed from the agent's own self observation (off = the paper's encoder)."""
    action_shield: bool = False
    """Remove the actions the agent can see would collide (its local obstacle window, position
    and velocity: :mod:`sagmcs.env.shield`) from acting and from the learner's targets (off =
    the paper's policy, which may fly into obstacles and walls)."""


@dataclass(frozen=True)
class LearningConfig:
    """Optimisation (DESIGN §3)."""

    gamma: float = 0.99
    """Discount."""
    lr: float = 1e-4
    """Adam learning rate."""
    lr_final_fraction: float = 1.0
    """The learning rates (networks and temperature) fall linearly with the share of training
    done, from ``lr`` to ``lr_final_fraction``·``lr`` at the end (CleanRL's ``anneal_lr``; 1 =
    constant, as the paper). Read from the episode counters, so a resumed run continues it."""
    lr_drop_at: float = 1.0
    """From this share of training done on, the learning rates (networks and temperature) are
    also multiplied by ``lr_drop_factor``: a step decay that all but stops learning for the last
    part of the run, after the anneal above (1 = no drop)."""
    lr_drop_factor: float = 0.1
    """The step decay's factor (used only when ``lr_drop_at`` < 1)."""
    batch_size: int = 256
    """Joint transitions (one env step, all agents) per update."""
    target_update_interval: int = 20
    """Hard target copy every this many updates."""
    policy_average: float = 0.0
    """Decay of an exponential moving average of the online network's weights, taken after every
    update (Polyak averaging of the policy, ``torch.optim.swa_utils``): the averaged network is
    what evaluations score, ``best.pt`` keeps and a checkpoint's policy is (evaluate, compare,
    export); acting and the Q-targets keep the online weights. 0 = no average; 0.999 averages
    over about the last 1,000 updates."""
    episodes: int = 50_000
    """Training length in episodes."""
    checkpoint_interval_s: float = 120.0
    """Seconds between periodic checkpoints (latest.pt); the first comes right after the first
    updates, so a run killed early still resumes."""
    checkpoint_replay: bool = True
    """latest.pt holds the replay's contents too (about 7 kB per stored env step), so that a
    resumed run continues exactly, with no refill wait; false: small checkpoints, and a resumed
    run refills its replay from scratch."""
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
    epsilon_soft_floor: float = 0.0
    """ε the stochastic policies (soft-Q, MAAC) decay to at the end of training (the paper: 0)."""
    epsilon_decay_fraction: float = 0.6
    """Fraction of training over which ε decays."""
    seed: int = 0
    """Training seed."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this in the loss (targets keep a CPU-friendly magnitude)."""
    precision: str = "fp32"
    """Learner arithmetic: fp32 (the reference), bf16 (autocast for the networks: AMX on CPU,
    tensor cores on a GPU) or auto (bf16 where the learner's device has it in hardware, else fp32:
    emulated bf16 is about 10× slower)."""
    device: str = "auto"
    """Where the learner's networks and batches live: auto (cuda when torch sees a GPU, else
    cpu), cpu or cuda. Acting and evaluation stay on CPU."""
    n_step: int = 1
    """Steps of reward summed before bootstrapping (n-step returns, as in Ape-X/R2D2; 1 = the
    paper's one-step target). Uncorrected: the intermediate steps' entropy terms are left out."""
    explore_to_station_below: float = 0.0
    """Battery φ below which an exploratory (ε) action flies toward the nearest station at full
    thrust instead of being uniform (0 = off, as the paper). Uses the agent's own observation."""
    demo_fraction: float = 0.0
    """Learning from demonstrations (DQfD, Hester et al. 2018; 0 = off, as the paper): this share
    of each acting batch's envs is flown by the greedy heuristic, their episodes are kept in a
    demonstration replay of ``demo_fraction``·replay.capacity steps that newer episodes of the
    policy never evict, and this share of every learner batch is drawn from it."""
    demo_margin: float = 0.0
    """Margin l of DQfD's supervised loss on demonstrated UAV-steps, max_a[Q(s,a) + l·(a ≠ a_E)]
    − Q(s, a_E), added to the TD loss with weight 1 (0 = demonstrations are ordinary data)."""
    demo_margin_below: float = 1.0
    """Apply the margin only where the UAV's battery φ is below this (1 = every demonstrated
    step; 0.3 = only where greedy heads for a station)."""


@dataclass(frozen=True)
class ReplayConfig:
    """Replay storage (DESIGN §4.3)."""

    capacity: int = 25_000
    """Env steps held."""
    min_size: int = 1_000
    """Env steps before learning starts."""
    samples_per_insert: float = 10.0
    """The replay ratio: transitions the learner samples per env step stored, in both modes (the
    serial trainer runs that many batches' worth of updates after each acting batch; the
    distributed replay's rate limiter holds it). Updates per episode = this × T / batch_size."""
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
    num_learners: int = 1
    """Learner processes training as one data-parallel group (``sagmcs.learning.group``): each
    takes ``learning.batch_size / num_learners`` rows an update and their gradients are averaged,
    so the group makes one learner's updates faster; 1 = the single learner."""
    sample_batches: int = 8
    """Learner batches each sample call to the shards renders at once (the learner trains on them in
    turn while the next such chunk is prefetched): fewer, larger transfers than one call per
    update; a chunk's batches were drawn up to this many updates before they train. Fewer when a
    chunk would exceed 64 MB (the ``paper`` preset: one) or not fit a replay shard."""
    learner_threads: int = 0
    """Torch threads of the learner; 0 = its cores when ``pin_cores`` applies (all but ⌈num_actors /
    2⌉ of the machine), else the CPU count of its machine (the learner is the usual bottleneck;
    rollout actors, shards and the evaluator run one thread each)."""
    pin_cores: bool = True
    """On a one-node cluster on the driver's machine, pin the learner to ``learner_threads`` cores of
    its own and every other component to the rest (no pinning with fewer than 2 cores, or none
    left); elsewhere Ray places the processes."""
    prefetch_targets: bool = True
    """With pinned cores, the learner computes the next batch's target-network values on a thread
    on the other components' cores while it updates (the same values; not across a target copy).
    Not in a learner group, whose ranks compute them while their gradients are reduced."""
    shard_targets: bool = True
    """Replay shards compute the target network's values of the batches they render, from the
    target weights a CPU learner sends them at each copy; its update skips that forward pass.
    Values of an older target are never used (the learner computes those)."""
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
    keep_policies: bool = False
    """Keep the policy of every evaluation as ``checkpoints/evaluated/u<updates>.pt`` (a
    weights-only file like best.pt: 5.5 MB for ``paper-cpu``), so that a run's curve can be
    evaluated held out afterwards point by point, or its checkpoints compared or averaged;
    false: only best.pt and latest.pt."""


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
        return asdict(self)

    @property
    def updates_per_episode(self) -> float:
        """Learner updates per stored episode that the replay ratio asks for:
        replay.samples_per_insert × env.episode_length / learning.batch_size."""
        return self.replay.samples_per_insert * self.env.episode_length / self.learning.batch_size
