"""Why a learned policy drains, or charges too often: per battery band, how a policy moves
relative to the nearest station, when it arrives at stations, and whether its Q-values prefer
flying toward a station more when the battery is low.

    python docs/scripts/charging_diagnostics.py RUN_DIR_OR_CHECKPOINT [...] [--episodes 16]

Table 1 (behaviour, ε = 0, seed 99): share of UAV-steps in each battery band and the mean change
of the distance to the nearest station per step (negative = approaching); greedy on the same
worlds for reference. Table 2 (values, states of a random policy, seed 3): mean of
Q(full thrust toward the nearest station) − Q(full thrust away from it) for φ < 0.2 and φ > 0.7.
A policy that manages its battery approaches stations at low φ and has a larger toward-minus-away
gap at low φ than at high φ. Arrivals (same episodes as Table 1): station arrivals per
UAV-episode, the median battery φ on arrival and the share of arrivals above φ = 0.5 (charging
early), and the share of UAV-steps at a station that still cover a PoI."""

from __future__ import annotations

import argparse

import numpy as np
import torch

from sagmcs.env.batched import SagMcsEnv
from sagmcs.env.physics import ACTION_DIRECTION
from sagmcs.env.reward import nearest_station
from sagmcs.models import build_model, obs_to_torch
from sagmcs.policies import make_policy
from sagmcs.rollout import evaluate_policy
from sagmcs.train.checkpoint import load_checkpoint, policy_state
from sagmcs.train.builder import evaluate_network

BANDS = ((0.0, 1e-3), (1e-3, 0.15), (0.15, 0.3), (0.3, 0.5), (0.5, 1.01))


class _Trace:
    def __init__(self, env):
        self.env, self.rows = env, []

    def record(self, info):
        s = self.env.state
        charging = info.get("charging", np.zeros_like(s.battery, dtype=bool))
        terms = self.env.last_terms if "charging" in info else None
        covering = terms.r_self > 0 if terms is not None else np.zeros_like(charging)
        self.rows.append((s.battery.copy(), nearest_station(s.uav_xy, self.env.world.station_xy),
                          charging.copy(), covering.copy()))


def behaviour(cfg, payload, episodes: int) -> tuple[str, str]:
    traces = []
    factory = lambda env: traces.append(_Trace(env)) or traces[-1]  # noqa: E731
    if payload is None:
        evaluate_policy(cfg, lambda env: make_policy("greedy", env), episodes, 99,
                        recorder_factory=factory)
    else:
        evaluate_network(cfg, policy_state(payload), float(payload["learner"]["alpha"]),
                         episodes, 99, recorder_factory=factory)
    battery = np.array([r[0] for r in traces[0].rows])[:-1]
    dist = np.array([r[1] for r in traces[0].rows])
    step = dist[1:] - dist[:-1]
    cells = []
    for lo, hi in BANDS:
        m = (battery >= lo) & (battery < hi)
        cells.append(f"φ∈[{lo:g},{hi:g}) {m.mean():.2f} {step[m].mean() if m.any() else np.nan:+.2f}")
    return " | ".join(cells), arrivals(traces[0].rows)


def arrivals(rows) -> str:
    """Station arrivals from a trace: per UAV-episode, φ on arrival, PoIs covered at stations."""
    battery = np.array([r[0] for r in rows])              # (T + 1, E, U), before each step
    charging = np.array([r[2] for r in rows])             # (T + 1, E, U), row 0: at reset
    covering = np.array([r[3] for r in rows])
    new = charging[1:] & ~charging[:-1]
    on_arrival = battery[:-1][new]
    E, U = battery.shape[1:]
    if not on_arrival.size:
        return "no arrivals"
    return (f"{on_arrival.size / (E * U):.2f} per UAV-episode, φ on arrival median "
            f"{np.median(on_arrival):.2f}, {np.mean(on_arrival > 0.5):.0%} above 0.5; "
            f"{covering[1:][charging[1:]].mean():.0%} of UAV-steps at a station cover a PoI")


def toward_minus_away(cfg, payload) -> tuple[float, float]:
    model = build_model(cfg.model, cfg.env)
    model.load_state_dict(policy_state(payload))
    model.eval()
    env = SagMcsEnv(cfg.env, cfg.reward, num_envs=16, seed=0)
    policy = make_policy("random", env, seed=1)
    obs, info = env.reset(seed=3)
    hidden, low, high = None, [], []
    for _ in range(80):
        with torch.no_grad():
            q, hidden = model(obs_to_torch(obs, info["adjacency"]), hidden)
        delta = obs["self"][..., 5:].reshape(*obs["self"].shape[:2], -1, 2)
        near = np.take_along_axis(delta, (delta ** 2).sum(-1).argmin(-1)[..., None, None], -2)[..., 0, :]
        cos = near @ ACTION_DIRECTION[9:].T                       # full-thrust directions
        qf = q.numpy()[..., 9:]
        gap = (np.take_along_axis(qf, cos.argmax(-1)[..., None], -1)
               - np.take_along_axis(qf, cos.argmin(-1)[..., None], -1))[..., 0]
        phi = obs["self"][..., 4]
        low += list(gap[phi < 0.2])
        high += list(gap[phi > 0.7])
        obs, _, _, _, info = env.step(policy.act(obs, info))
    return float(np.mean(low)), float(np.mean(high))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--episodes", type=int, default=16)
    args = p.parse_args()
    cfg = None
    for path in args.checkpoints:
        cfg, payload = load_checkpoint(path)
        low, high = toward_minus_away(cfg, payload)
        moves, stations = behaviour(cfg, payload, args.episodes)
        print(f"{path}\n  behaviour: {moves}\n  arrivals: {stations}\n"
              f"  Q(toward) − Q(away): φ<0.2 {low:+.3f}   φ>0.7 {high:+.3f}")
    moves, stations = behaviour(cfg, None, args.episodes)
    print(f"greedy\n  behaviour: {moves}\n  arrivals: {stations}")


if __name__ == "__main__":
    main()
