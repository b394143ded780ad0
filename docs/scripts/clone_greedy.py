"""Can the network imitate greedy at all? Behaviour cloning of the greedy heuristic on a preset.

    python docs/scripts/clone_greedy.py [--preset small] [--set model.station_features=true] …

Rolls out greedy on training worlds, trains the preset's ms-SDRGN network (without its GRU, so no
hidden states are needed) by cross-entropy on greedy's actions, then reports the held-out action
accuracy below and above 30 % battery and evaluates the cloned policy (argmax, ε = 0) on
``--eval-episodes`` held-out episodes next to greedy. A network that cannot clone greedy's trips to a
station (visits ≈ random's, drained share ≈ random's) cannot be expected to learn them by RL either:
this is the check that found the missing nearest-station features (docs/results.md).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from sagmcs.config import load_config
from sagmcs.env.batched import SagMcsEnv
from sagmcs.learning.learner import _tensors
from sagmcs.models import build_model
from sagmcs.policies import GreedyPolicy, make_policy
from sagmcs.replay import CompactReplay, EpisodeCollector
from sagmcs.rollout import evaluate_policy
from sagmcs.seeds import episode_seed
from sagmcs.train.builder import evaluate_network


def greedy_replay(cfg, batches: int, envs: int, seed: int) -> CompactReplay:
    replay = CompactReplay(cfg.env, batches * envs * cfg.env.episode_length, 0, seed=seed)
    for b in range(batches):
        env = SagMcsEnv(cfg.env, cfg.reward, num_envs=envs, seed=episode_seed(seed, b))
        policy = GreedyPolicy(env)
        obs, info = env.reset()
        collector = EpisodeCollector(env, 0)
        collector.start(info, None)
        for _ in range(cfg.env.episode_length):
            actions = policy.act(obs, info)
            obs, reward, _, _, info = env.step(actions)
            collector.add(actions, reward, info, None)
        for episode in collector.finish(0):
            replay.add(episode)
    return replay


def accuracy(model, batch) -> tuple[float, float]:
    inp, _, _, _, actions, _, _ = _tensors(batch)
    with torch.no_grad():
        q, _ = model(inp, None)
    right = (q.argmax(-1) == actions).numpy()
    low = batch["obs"]["self"][..., 4] < 0.3
    return float(right[low].mean()), float(right[~low].mean())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--batches", type=int, default=8, help="greedy rollouts of --envs episodes")
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--updates", type=int, default=3000)
    p.add_argument("--eval-episodes", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    cfg = load_config(args.preset, ["model.recurrent=false", *args.set])
    train = greedy_replay(cfg, args.batches, args.envs, args.seed)
    held_out = greedy_replay(cfg, 1, args.envs, args.seed + 1)
    model = build_model(cfg.model, cfg.env)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(args.seed)
    for update in range(1, args.updates + 1):
        inp, _, _, _, actions, _, _ = _tensors(train.sample(64, rng))
        q, _ = model(inp, None)
        loss = torch.nn.functional.cross_entropy(q.reshape(-1, q.shape[-1]), actions.reshape(-1))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if update % 500 == 0 or update == args.updates:
            low, high = accuracy(model, held_out.sample(min(1000, len(held_out)), 1))
            print(f"update {update}: loss {loss.item():.3f}, held-out accuracy φ < 0.3 {low:.2f}, "
                  f"φ ≥ 0.3 {high:.2f}", flush=True)
    weights = {k: v.detach().clone() for k, v in model.state_dict().items()}
    cloned = evaluate_network(cfg, weights, 1e-3, args.eval_episodes, 2026)   # α → 0: argmax
    greedy = evaluate_policy(cfg, lambda env: make_policy("greedy", env), args.eval_episodes, 2026)
    print("policy  |  CFE  | reward | drained | station visits")
    for name, r in (("cloned", cloned), ("greedy", greedy)):
        print(f"{name:7} | {r['cfe'].mean():.3f} | {r['reward'].mean():6.0f} | "
              f"{r['drained_share'].mean():.3f}   | {r['station_visits'].mean():.2f}")


if __name__ == "__main__":
    main()
