"""Compact replay storage (DESIGN §4.3): a fixed-capacity ring of env steps holding whole episodes,
rendering observations at sample time with the environment's own code.

Layout. The step ring has ``capacity_steps`` rows; row r holds transition t of one episode: the
state at t (positions, velocities, batteries, satellite cells, packed adjacency, hidden state), the
action and the reward. Episodes occupy consecutive rows (modulo the capacity) in insertion order, so
the live rows are always ``[head, head + len)`` mod capacity and the oldest episodes are evicted
first. The state after an episode's last transition lives with the episode's static world in a slot
pool (one slot per live episode), which is itself a stacked :class:`~sagmcs.env.world.World`: a
sampled batch is rendered in one :func:`~sagmcs.env.observe.observe` call with ``env_index``
mapping each sampled state to its episode's slot, so no raster is copied per sample.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from sagmcs.config import Config, EnvConfig
from sagmcs.env.observe import State, observe
from sagmcs.env.world import World
from sagmcs.replay.episode import (STATE, STEP, WORLD, Episode, episode_fields, hidden_dtype_of,
                                   to_hidden, unpack_adjacency)
from sagmcs.replay.samplers import Sampler, uniform

OBS_KEYS = ("local", "satellite", "satellite_cell", "self")


def _env_cfg(cfg) -> EnvConfig:
    if isinstance(cfg, Config):
        return cfg.env
    if isinstance(cfg, EnvConfig):
        return cfg
    raise ValueError(f"env_cfg: expected an EnvConfig (or Config), got {type(cfg).__name__}")


def obs_shapes(env_cfg) -> dict[str, tuple[int, ...]]:
    """Per-env-step shapes of the batched observation dict (without the leading E axis)."""
    c = _env_cfg(env_cfg)
    U, S, Ls = c.num_uavs, c.window, c.satellite_size
    return {"local": (U, 3, S, S), "satellite": (3, Ls, Ls), "satellite_cell": (U, 2),
            "self": (U, c.self_dim)}


def full_obs_bytes_per_step(env_cfg) -> int:
    """Bytes of one env step's observation and next observation stored as float32 arrays, in the
    batched API's layout (the satellite map once per env plus each UAV's snapshot cell)."""
    return 2 * 4 * sum(math.prod(s) for s in obs_shapes(env_cfg).values())


def concat_batches(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """One batch of the rows of ``parts`` in order (sampled batches: nested dicts of arrays,
    None stays None), e.g. the parts a batch was sampled in from several replay shards."""
    if len(parts) == 1:
        return parts[0]
    out = {}
    for key, first in parts[0].items():
        if first is None:
            out[key] = None
        elif isinstance(first, dict):
            out[key] = concat_batches([p[key] for p in parts])
        else:
            out[key] = np.concatenate([p[key] for p in parts], axis=0)
    return out



def deal_batches(parts: list[dict[str, Any]], batches: int) -> list[dict[str, Any]]:
    """``batches`` batches of the rows of ``parts`` (e.g. the parts a chunk was sampled in from
    several replay shards): batch j joins block j of every part (:func:`_block`), so that each
    holds rows of every part alike, in contiguous arrays (one copy; a single part's blocks are
    views of it). ``batches`` = 1 gives the parts joined."""
    if isinstance(batches, bool) or int(batches) != batches or batches < 1:
        raise ValueError(f"batches: expected an integer >= 1, got {batches!r}")
    return [concat_batches([_take_rows(p, _block(_rows_of(p), int(batches), j)) for p in parts])
            for j in range(int(batches))]


def _block(rows: int, batches: int, j: int) -> slice:
    """The rows of a part of ``rows`` rows that :func:`deal_batches` gives batch ``j``."""
    return slice(j * rows // batches, (j + 1) * rows // batches)


def _rows_of(batch: dict[str, Any]) -> int:
    """The number of rows of a sampled batch (the length of its arrays)."""
    for value in batch.values():
        if isinstance(value, dict):
            return _rows_of(value)
        if value is not None:
            return len(value)
    raise ValueError("rows_of: a batch without arrays")


def _take_rows(batch: dict[str, Any], rows) -> dict[str, Any]:
    """The rows ``rows`` (a slice or index array) of a sampled batch (nested dicts of arrays)."""
    return {key: None if value is None else _take_rows(value, rows) if isinstance(value, dict)
            else value[rows] for key, value in batch.items()}

class CompactReplay:
    """Fixed-capacity ring of ``capacity_steps`` env steps (transitions) holding whole episodes.

        replay = CompactReplay(cfg.env, capacity_steps=25_000, hidden_size=256)
        for ep in collector.finish(version):
            replay.add(ep)
        batch = replay.sample(256)        # obs/next_obs rendered now; see sample()

    ``hidden_dtype`` is the storage dtype of hidden states (float16 by default, see
    :mod:`sagmcs.replay.episode`); samples always return them as float32.
    """

    def __init__(self, env_cfg, capacity_steps: int, hidden_size: int, seed: int = 0,
                 hidden_dtype="float16"):
        self.cfg = c = _env_cfg(env_cfg)
        if int(capacity_steps) != capacity_steps or capacity_steps < 1:
            raise ValueError(f"capacity_steps: expected an integer >= 1, got {capacity_steps!r}")
        if int(hidden_size) != hidden_size or hidden_size < 0:
            raise ValueError(f"hidden_size: expected an integer >= 0, got {hidden_size!r}")
        self.capacity = int(capacity_steps)
        self.hidden_size = H = int(hidden_size)
        self.hidden_dtype = hidden_dtype_of(hidden_dtype)
        self._rng = np.random.default_rng(seed)
        N = self.capacity

        # Step ring: row r = one transition (state t, action t, reward t).
        self._fields = episode_fields(c, H, self.hidden_dtype)
        self._rows = {f.name: np.empty((N,) + f.shape, f.dtype)
                      for f in self._fields if f.per != WORLD}
        self._rows["slot"] = np.empty(N, np.int32)       # episode slot of the row
        self._rows["t"] = np.empty(N, np.int32)          # step index within its episode

        # Slot pool: static world + final state + bookkeeping of each live episode.
        self._num_slots = 0
        self._slots: dict[str, np.ndarray] = {}
        self._grow_slots(max(2, -(-self.capacity // max(1, c.episode_length)) + 1))
        self._free: list[int] = list(range(self._num_slots - 1, -1, -1))
        self._live: deque[int] = deque()      # slots of live episodes, oldest first
        self._head = 0                         # ring row of the oldest live transition
        self._used = 0                         # live transitions
        self._episodes_added = 0
        self._steps_added = 0

    # ------------------------------------------------------------------ sizes
    def __len__(self) -> int:
        return self._used

    @property
    def num_episodes(self) -> int:
        return len(self._live)

    @property
    def episodes_added(self) -> int:
        return self._episodes_added

    @property
    def steps_added(self) -> int:
        return self._steps_added

    def _row_bytes(self) -> int:
        return sum(a.nbytes // a.shape[0] for a in self._rows.values())

    def _slot_bytes(self) -> int:
        return sum(a.nbytes // a.shape[0] for a in self._slots.values())

    def nbytes(self) -> int:
        """Bytes of every array the replay holds (allocated at full capacity up front)."""
        return sum(a.nbytes for a in self._rows.values()) + sum(a.nbytes for a in self._slots.values())

    def stored_nbytes(self) -> int:
        """Bytes of the live contents: live rows plus the slots of live episodes."""
        return self._used * self._row_bytes() + len(self._live) * self._slot_bytes()

    def bytes_per_step(self) -> float:
        """Stored bytes per stored env step, each episode's static world and final state
        amortised over its steps."""
        if self._used == 0:
            raise ValueError("bytes_per_step: the replay is empty")
        return self.stored_nbytes() / self._used

    def stats(self) -> dict:
        return {"steps": self._used, "episodes": len(self._live), "capacity_steps": self.capacity,
                "episodes_added": self._episodes_added, "steps_added": self._steps_added,
                "nbytes": self.nbytes(), "stored_nbytes": self.stored_nbytes()}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The live contents, oldest first, as tensors (``torch.load(weights_only=True)`` reads
        them), the counters and the replay's own generator: :meth:`load_state_dict` of it into a
        replay of the same shapes samples exactly what this one would."""
        import torch
        rows = (self._head + np.arange(self._used)) % self.capacity
        live = np.asarray(self._live, dtype=np.int64)
        renumber = np.zeros(max(self._num_slots, 1), np.int32)
        renumber[live] = np.arange(len(live), dtype=np.int32)
        stored = {name: renumber[arr[rows]] if name == "slot" else arr[rows]
                  for name, arr in self._rows.items()}
        return {"rows": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in stored.items()},
                "slots": {k: torch.from_numpy(np.ascontiguousarray(v[live]))
                          for k, v in self._slots.items()},
                "episodes_added": self._episodes_added, "steps_added": self._steps_added,
                "rng": self._rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Replaces the contents with those of :meth:`state_dict` (live rows from ring row 0)."""
        rows = {k: np.asarray(v) for k, v in state["rows"].items()}
        slots = {k: np.asarray(v) for k, v in state["slots"].items()}
        used, live = len(rows["slot"]), len(slots["length"])
        if set(rows) != set(self._rows) or set(slots) != set(self._slots) or used > self.capacity:
            raise ValueError(f"load_state_dict: a replay of {used} steps and fields "
                             f"{sorted(rows)} does not fit this one ({self.capacity} steps)")
        while self._num_slots < live + 1:
            self._grow_slots(2 * self._num_slots)
        for name, arr in self._rows.items():
            arr[:used] = rows[name]
        for name, arr in self._slots.items():
            arr[:live] = slots[name]
        self._live = deque(range(live))
        self._free = list(range(self._num_slots - 1, live - 1, -1))
        self._head, self._used = 0, used
        self._episodes_added = int(state["episodes_added"])
        self._steps_added = int(state["steps_added"])
        self._rng.bit_generator.state = state["rng"]

    # ------------------------------------------------------------------ insertion
    def add(self, episode: Episode) -> None:
        """Insert one episode, evicting the oldest episodes as needed."""
        self._check_episode(episode)
        n = episode.num_steps
        while self.capacity - self._used < n:
            self._evict_oldest()
        if not self._free:
            self._grow_slots(2 * self._num_slots)
        slot = self._free.pop()
        s = self._slots
        hidden = episode.hidden
        if self.hidden_size and hidden.dtype != self.hidden_dtype:
            hidden = to_hidden(hidden, self.hidden_dtype, "add")
        cols = {f.name: hidden if f.name == "hidden" else getattr(episode, f.name)
                for f in self._fields}
        for f in self._fields:
            if f.per == WORLD:
                s[f.name][slot] = cols[f.name]
            elif f.per == STATE:
                s[f"final_{f.name}"][slot] = cols[f.name][n]
        s["length"][slot] = n
        s["weights_version"][slot] = episode.weights_version
        s["episode_id"][slot] = self._episodes_added

        start = (self._head + self._used) % self.capacity
        first = min(n, self.capacity - start)
        for name, arr in self._rows.items():
            if name == "slot":
                src = np.full(n, slot, np.int32)
            elif name == "t":
                src = np.arange(n, dtype=np.int32)
            else:
                src = cols[name][:n]
            arr[start:start + first] = src[:first]
            if first < n:
                arr[:n - first] = src[first:]
        self._live.append(slot)
        self._used += n
        self._episodes_added += 1
        self._steps_added += n

    def _evict_oldest(self) -> None:
        slot = self._live.popleft()
        n = int(self._slots["length"][slot])
        self._head = (self._head + n) % self.capacity
        self._used -= n
        self._free.append(slot)

    def _grow_slots(self, num: int) -> None:
        # per slot: the static world, the final state (row T of each state field) and bookkeeping
        spec = {f.name if f.per == WORLD else f"final_{f.name}": (f.shape, f.dtype)
                for f in self._fields if f.per != STEP}
        spec.update(length=((), np.int64), weights_version=((), np.int64), episode_id=((), np.int64))
        old, new = self._num_slots, num
        grown = {}
        for name, (shape, dtype) in spec.items():
            arr = np.empty((new,) + shape, dtype)
            if old:
                arr[:old] = self._slots[name]
            grown[name] = arr
        self._slots = grown
        if old:
            self._free.extend(range(new - 1, old - 1, -1))
        self._num_slots = new
        s = self._slots
        self._world = World(poi_xy=s["poi_xy"], poi_data=s["poi_data"], station_xy=s["station_xy"],
                            obstacle_grid=s["obstacle_grid"], local_static=s["local_static"],
                            satellite_static=s["satellite_static"])

    def _check_episode(self, ep) -> None:
        if not isinstance(ep, Episode):
            raise ValueError(f"add: expected an Episode, got {type(ep).__name__}")
        U, H = self.cfg.num_uavs, self.hidden_size
        n = ep.actions.shape[0] if getattr(ep.actions, "ndim", 0) >= 1 else -1
        if n < 1:
            raise ValueError(f"add: an episode needs at least one transition, got actions of shape "
                             f"{np.shape(ep.actions)}")
        if n > self.capacity:
            raise ValueError(f"add: the episode has {n} steps but the capacity is {self.capacity}")
        expect = {f.name: {WORLD: (), STATE: (n + 1,), STEP: (n,)}[f.per] + f.shape
                  for f in self._fields if f.name != "hidden"}
        for name, shape in expect.items():
            got = np.shape(getattr(ep, name))
            if got != shape:
                raise ValueError(f"episode.{name}: expected shape {shape} for this env config "
                                 f"(T = {n}), got {got}")
        if H == 0:
            if ep.hidden is not None:
                raise ValueError(f"episode.hidden: this replay has hidden_size 0 but the episode "
                                 f"holds hidden states of shape {np.shape(ep.hidden)}")
        elif ep.hidden is None or np.shape(ep.hidden) != (n + 1, U, H):
            got = None if ep.hidden is None else np.shape(ep.hidden)
            raise ValueError(f"episode.hidden: expected shape {(n + 1, U, H)}, got {got}")
        if int(ep.weights_version) != ep.weights_version:
            raise ValueError(f"episode.weights_version: expected an integer, got {ep.weights_version!r}")

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int, rng: np.random.Generator | int | None = None,
               n_step: int = 1, gamma: float = 1.0, sampler: Sampler = uniform) -> dict:
        """A batch of ``batch_size`` transitions that ``sampler`` picks from the live ones
        (default uniformly, with replacement; see :mod:`sagmcs.replay.samplers`), with
        observations rendered now:

        ``obs``/``next_obs`` (dicts: local (B,U,3,S,S), satellite (B,3,Ls,Ls), satellite_cell
        (B,U,2) int64, self (B,U,D)), ``adjacency``/``next_adjacency`` (B,U,U) bool, ``actions``
        (B,U) int64, ``rewards`` (B,U) float32, ``hidden``/``next_hidden`` (B,U,H) float32 (None when
        hidden_size = 0), ``done`` (B,) bool (always False: episode ends are truncations, so targets
        bootstrap), ``weights_version`` (B,) int64, and for bookkeeping ``episode_id`` (B,) (insertion
        counter of the episode) and ``t`` (B,) (step within the episode).

        ``rng``: a numpy Generator or seed; default the replay's own generator.

        ``n_step`` > 1 gives n-step transitions: ``rewards`` is Σ_{j<k} γ^j·r_{t+j} and
        ``next_*`` the state at t + k, with k = min(n_step, steps left in the episode); the batch
        then also holds ``discount`` (B,) float32 = γ^k for the bootstrap."""
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
        if self._used == 0:
            raise ValueError("sample: the replay is empty; add episodes first")
        if batch_size > self._used:
            raise ValueError(f"sample: batch_size {batch_size} exceeds the {self._used} stored steps")
        if rng is None:
            rng = self._rng
        elif not isinstance(rng, np.random.Generator):
            rng = np.random.default_rng(rng)
        if int(n_step) != n_step or n_step < 1:
            raise ValueError(f"n_step: expected an integer >= 1, got {n_step!r}")
        k = np.asarray(sampler(self._used, int(batch_size), rng))
        if k.shape != (batch_size,) or k.dtype.kind not in "iu" or k.min() < 0 \
                or k.max() >= self._used:
            raise ValueError(f"sampler: expected {batch_size} integer offsets in "
                             f"[0, {self._used}), got {k.dtype} {k.shape} in "
                             f"[{k.min() if k.size else '–'}, {k.max() if k.size else '–'}]")
        return self._gather((self._head + k) % self.capacity, int(n_step), float(gamma))

    def _gather(self, rows: np.ndarray, n_step: int = 1, gamma: float = 1.0) -> dict:
        """The batch for explicit ring rows (see :meth:`sample`); rows must be live."""
        rows = np.asarray(rows, dtype=np.int64)
        R, S = self._rows, self._slots
        B, U = len(rows), self.cfg.num_uavs
        slot = R["slot"][rows].astype(np.int64)
        t = R["t"][rows].astype(np.int64)
        steps = np.minimum(n_step, S["length"][slot].astype(np.int64) - t)    # k per sample
        last = t + steps == S["length"][slot]
        nxt = (rows + steps) % self.capacity
        fin = slot[last]

        def pair(name):
            cur = R[name][rows]
            nx = R[name][nxt]
            nx[last] = S[f"final_{name}"][fin]
            return cur, nx

        xy, nxy = pair("uav_xy")
        v, nv = pair("uav_v")
        bat, nbat = pair("battery")
        sat, nsat = pair("sat_cell")
        adj, nadj = pair("adjacency")

        both = State(uav_xy=np.concatenate([xy, nxy]), uav_v=np.concatenate([v, nv]),
                     battery=np.concatenate([bat, nbat]).astype(np.float64),
                     sat_cell=np.concatenate([sat, nsat]).astype(np.int64), t=-1)
        rendered = observe(self.cfg, self._world, both, env_index=np.concatenate([slot, slot]))
        obs = {key: rendered[key][:B] for key in OBS_KEYS}
        next_obs = {key: rendered[key][B:] for key in OBS_KEYS}

        hidden = next_hidden = None
        if self.hidden_size:
            h, nh = pair("hidden")
            hidden, next_hidden = h.astype(np.float32), nh.astype(np.float32)
        return {
            "obs": obs, "next_obs": next_obs,
            "adjacency": unpack_adjacency(adj, U), "next_adjacency": unpack_adjacency(nadj, U),
            "actions": R["actions"][rows].astype(np.int64),
            "rewards": self._n_step_rewards(rows, steps, gamma) if n_step > 1 else R["rewards"][rows],
            "hidden": hidden, "next_hidden": next_hidden,
            "done": np.zeros(B, dtype=bool),
            "weights_version": S["weights_version"][slot],
            "episode_id": S["episode_id"][slot], "t": t,
            **({"discount": (gamma ** steps).astype(np.float32)} if n_step > 1 else {}),
        }

    def _n_step_rewards(self, rows: np.ndarray, steps: np.ndarray, gamma: float) -> np.ndarray:
        """(B, U) float32 Σ_{j<k} γ^j·r_{t+j}; rows t..t+k−1 of an episode are consecutive.
        Rows past a sample's k are read but never enter the sum: beyond the newest step they
        are unwritten memory (np.empty), where a NaN times a zero weight would be NaN."""
        j = np.arange(int(steps.max()))
        idx = (rows[:, None] + j) % self.capacity                         # (B, n)
        rewards = self._rows["rewards"][idx]                              # (B, n, U), a copy
        rewards[j[None, :] >= steps[:, None]] = 0.0
        return (rewards * (gamma ** j)[None, :, None]).sum(1).astype(np.float32)
