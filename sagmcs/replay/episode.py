"""Compact episodes (DESIGN §4.3): one env's static world once, plus its dynamic state per step.

Observations are a pure function of (static world, dynamic state) (DESIGN §1.5), so an episode keeps
only what :func:`sagmcs.env.observe.observe` reads, in dtypes that reproduce the observations
bit for bit:

- ``uav_xy`` and ``uav_v`` stay float64: float32 positions change ``floor(x)`` near cell borders and
  both change the float32 self features by double rounding (checked on the tiny, small and paper
  presets);
- ``battery`` is float32: the self view only casts it to float32, so the cast loses nothing;
- ``sat_cell`` is int16 (satellite blocks are < 2^15), ``adjacency`` is bit-packed, actions int8
  (17 actions), rewards float32;
- hidden states default to float16 (``hidden_dtype``): a GRU state lies in [−1, 1] where float16
  keeps 11 significant bits (relative error ≤ 2^-11), and at the paper preset float32 hidden states
  alone (20·256·4 B per step) would exceed the 1/20 byte budget. ``hidden_dtype="float32"`` stores
  them exactly. A value outside float16's range raises instead of becoming inf.

Recurrent scheme (DESIGN §3): ``hidden[t]`` is the state the actor fed in at step t, so a
transition t uses ``hidden[t]`` and its target uses ``hidden[t + 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sagmcs.env.physics import NUM_ACTIONS

HIDDEN_DTYPES = ("float16", "float32")
#: Where an episode array lives: once per episode (the static world), one row per state
#: t = 0..T, or one row per transition t = 0..T−1.
WORLD, STATE, STEP = "world", "state", "step"


@dataclass(frozen=True)
class EpisodeField:
    name: str
    per: str                      # WORLD, STATE or STEP
    shape: tuple[int, ...]        # without the leading T+1 or T rows
    dtype: np.dtype


def episode_fields(env_cfg, hidden_size: int = 0, hidden_dtype="float16") -> tuple[EpisodeField, ...]:
    """The one table of a compact episode's arrays (name, where, shape, dtype) for an env config:
    what the collector records, the replay stores and checks."""
    c, U = env_cfg, env_cfg.num_uavs
    L, R, Ls = c.map_size, c.r_obs, c.satellite_size
    P = L + 2 * R
    f64, f32 = np.dtype(np.float64), np.dtype(np.float32)
    fields = [
        EpisodeField("poi_xy", WORLD, (c.num_pois, 2), f64),
        EpisodeField("poi_data", WORLD, (c.num_pois,), f64),
        EpisodeField("station_xy", WORLD, (c.num_stations, 2), f64),
        EpisodeField("obstacle_grid", WORLD, (L, L), np.dtype(bool)),
        EpisodeField("local_static", WORLD, (2, P, P), f32),
        EpisodeField("satellite_static", WORLD, (2, Ls, Ls), f32),
        EpisodeField("uav_xy", STATE, (U, 2), f64),
        EpisodeField("uav_v", STATE, (U, 2), f64),
        EpisodeField("battery", STATE, (U,), f32),
        EpisodeField("sat_cell", STATE, (U, 2), np.dtype(np.int16)),
        EpisodeField("adjacency", STATE, ((U * U + 7) // 8,), np.dtype(np.uint8)),
        EpisodeField("actions", STEP, (U,), np.dtype(np.int8)),
        EpisodeField("rewards", STEP, (U,), f32),
    ]
    if hidden_size:
        fields.append(EpisodeField("hidden", STATE, (U, int(hidden_size)),
                                   hidden_dtype_of(hidden_dtype)))
    return tuple(fields)


def hidden_dtype_of(name) -> np.dtype:
    dt = np.dtype(name)
    if dt.name not in HIDDEN_DTYPES:
        raise ValueError(f"hidden_dtype: expected one of {', '.join(HIDDEN_DTYPES)}, got {dt.name}")
    return dt


def to_hidden(values: np.ndarray, dtype: np.dtype, what: str) -> np.ndarray:
    """Cast hidden states to the storage dtype, refusing non-finite or out-of-range values."""
    with np.errstate(over="ignore"):            # an overflow is refused below, not warned
        out = np.asarray(values).astype(dtype)
    if not np.isfinite(out).all():
        if not np.isfinite(values).all():
            raise ValueError(f"{what}: hidden states hold NaN or inf")
        raise ValueError(f"{what}: hidden states exceed the {dtype.name} range "
                         f"(max |h| = {np.abs(values).max():.3g}); use hidden_dtype='float32'")
    return out


def pack_adjacency(adj: np.ndarray) -> np.ndarray:
    """(..., U, U) bool -> (..., ceil(U²/8)) uint8."""
    adj = np.asarray(adj, dtype=bool)
    return np.packbits(adj.reshape(adj.shape[:-2] + (-1,)), axis=-1)


def unpack_adjacency(packed: np.ndarray, num_uavs: int) -> np.ndarray:
    """Inverse of :func:`pack_adjacency`: (..., U, U) bool."""
    bits = np.unpackbits(packed, axis=-1, count=num_uavs * num_uavs)
    return bits.reshape(packed.shape[:-1] + (num_uavs, num_uavs)).view(bool)


@dataclass
class Episode:
    """One env's episode of T transitions (T + 1 states), compactly stored."""

    # static world, once
    poi_xy: np.ndarray            # (K, 2) float64
    poi_data: np.ndarray          # (K,) float64
    station_xy: np.ndarray        # (C, 2) float64
    obstacle_grid: np.ndarray     # (L, L) bool
    local_static: np.ndarray      # (2, L+2R, L+2R) float32
    satellite_static: np.ndarray  # (2, Ls, Ls) float32
    # dynamic state per step t = 0..T
    uav_xy: np.ndarray            # (T+1, U, 2) float64
    uav_v: np.ndarray             # (T+1, U, 2) float64
    battery: np.ndarray           # (T+1, U) float32
    sat_cell: np.ndarray          # (T+1, U, 2) int16
    adjacency: np.ndarray         # (T+1, ceil(U²/8)) uint8, packed (see unpack_adjacency)
    # per transition t = 0..T-1
    actions: np.ndarray           # (T, U) int8
    rewards: np.ndarray           # (T, U) float32
    hidden: np.ndarray | None = None  # (T+1, U, H) float16 or float32; None without memory
    weights_version: int = 0
    meta: dict = field(default_factory=dict)  # free-form (e.g. seed, actor id); not used here

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def num_uavs(self) -> int:
        return int(self.actions.shape[1])

    @property
    def hidden_size(self) -> int:
        return 0 if self.hidden is None else int(self.hidden.shape[-1])

    def adjacency_matrix(self) -> np.ndarray:
        """(T+1, U, U) bool."""
        return unpack_adjacency(self.adjacency, self.num_uavs)

    def nbytes(self) -> int:
        return sum(v.nbytes for v in vars(self).values() if isinstance(v, np.ndarray))


class EpisodeCollector:
    """Records the E episodes of a batched :class:`~sagmcs.env.batched.SagMcsEnv` as they run.

        obs, info = env.reset()
        collector.start(info, h0)                  # h0 (E, U, H) float32, or None if hidden_size=0
        for t in range(T):
            obs, r, term, trunc, info = env.step(actions)
            collector.add(actions, r, info, h1)    # h1: the hidden state the policy produced
        episodes = collector.finish(weights_version)   # one Episode per env

    It reads ``env.world`` and ``env.state`` itself; ``finish`` may also be called early (a chunk
    of an episode). After ``finish`` call ``start`` again.
    """

    def __init__(self, env, hidden_size: int, hidden_dtype="float16"):
        if int(hidden_size) != hidden_size or hidden_size < 0:
            raise ValueError(f"hidden_size: expected an integer >= 0, got {hidden_size!r}")
        self.env = env
        self.hidden_size = int(hidden_size)
        self.hidden_dtype = hidden_dtype_of(hidden_dtype)
        self.num_envs, self.num_uavs = env.num_envs, env.num_agents
        self.max_steps = env.cfg.episode_length
        self._active = False

    # ------------------------------------------------------------------ recording
    def start(self, info: dict, hidden: np.ndarray | None = None) -> None:
        """Call right after ``env.reset()`` with its info and the initial hidden states."""
        E, T, H = self.num_envs, self.max_steps, self.hidden_size
        state = self.env.state
        self._world = self.env.world
        self._t0 = state.t
        self._n = 0
        self._fields = episode_fields(self.env.cfg, H, self.hidden_dtype)
        self._arrays = {f.name: np.empty((E, T + (f.per == STATE)) + f.shape, f.dtype)
                        for f in self._fields if f.per != WORLD}
        self._record(0, state, info, hidden, "start")
        self._active = True

    def add(self, actions, reward, info: dict, next_hidden: np.ndarray | None = None) -> None:
        """Call after each ``env.step(actions)`` with its reward, info and the next hidden states."""
        if not self._active:
            raise ValueError("add: call start(info, hidden) after env.reset() first")
        E, U = self.num_envs, self.num_uavs
        state = self.env.state
        if self.env.world is not self._world:
            raise ValueError("add: the env was reset since start(); call finish() and start() again")
        if state.t != self._t0 + self._n + 1:
            raise ValueError(f"add: the env is at t = {state.t} but the collector expected "
                             f"t = {self._t0 + self._n + 1}; call add() once after every env.step()")
        if self._n >= self.max_steps:
            raise ValueError(f"add: the episode already holds {self._n} steps (episode_length)")
        actions = np.asarray(actions)
        reward = np.asarray(reward)
        if actions.shape != (E, U):
            raise ValueError(f"actions: expected shape {(E, U)} (num_envs, num_uavs), "
                             f"got {actions.shape}")
        if not np.issubdtype(actions.dtype, np.integer) or actions.dtype == bool:
            raise ValueError(f"actions: expected an integer dtype, got {actions.dtype}")
        if actions.size and (actions.min() < 0 or actions.max() >= NUM_ACTIONS):
            raise ValueError(f"actions: expected values in 0..{NUM_ACTIONS - 1}, got min "
                             f"{actions.min()} max {actions.max()}")
        if reward.shape != (E, U):
            raise ValueError(f"reward: expected shape {(E, U)} (num_envs, num_uavs), got {reward.shape}")
        t = self._n
        self._arrays["actions"][:, t] = actions
        self._arrays["rewards"][:, t] = reward
        self._record(t + 1, state, info, next_hidden, "add")
        self._n += 1

    def finish(self, weights_version: int = 0) -> list[Episode]:
        """One :class:`Episode` per env, stamped with the weights version that collected it."""
        if not self._active:
            raise ValueError("finish: call start(info, hidden) after env.reset() first")
        if self._n == 0:
            raise ValueError("finish: no step recorded since start(); call add() after env.step()")
        if int(weights_version) != weights_version:
            raise ValueError(f"weights_version: expected an integer, got {weights_version!r}")
        n, w = self._n, self._world
        episodes = []
        for e in range(self.num_envs):
            world = {f.name: getattr(w, f.name)[e].copy() for f in self._fields if f.per == WORLD}
            rows = {f.name: self._arrays[f.name][e, :n + (f.per == STATE)].copy()
                    for f in self._fields if f.per != WORLD}
            episodes.append(Episode(**world, **rows, weights_version=int(weights_version)))
        self._active = False
        self._arrays = {}
        return episodes

    # ------------------------------------------------------------------ internals
    def _record(self, i: int, state, info: dict, hidden, what: str) -> None:
        E, U, H = self.num_envs, self.num_uavs, self.hidden_size
        if not isinstance(info, dict) or "adjacency" not in info:
            raise ValueError(f"{what}: info must be the env's info dict (with 'adjacency')")
        adj = np.asarray(info["adjacency"])
        if adj.shape != (E, U, U):
            raise ValueError(f"info['adjacency']: expected shape {(E, U, U)}, got {adj.shape}")
        if H == 0:
            if hidden is not None:
                raise ValueError(f"{what}: hidden_size is 0, so the hidden state must be None")
        else:
            if hidden is None:
                raise ValueError(f"{what}: expected hidden states of shape {(E, U, H)}, got None")
            hidden = np.asarray(hidden)
            if hidden.shape != (E, U, H):
                raise ValueError(f"{what}: hidden states: expected shape {(E, U, H)} "
                                 f"(num_envs, num_uavs, hidden_size), got {hidden.shape}")
            self._arrays["hidden"][:, i] = to_hidden(hidden, self.hidden_dtype, what)
        a = self._arrays
        a["uav_xy"][:, i] = state.uav_xy
        a["uav_v"][:, i] = state.uav_v
        a["battery"][:, i] = state.battery
        a["sat_cell"][:, i] = state.sat_cell
        a["adjacency"][:, i] = pack_adjacency(adj)
