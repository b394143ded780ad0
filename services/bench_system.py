"""``sagmcs bench system``: end-to-end env steps/s and updates/s of the serial trainer and of the
Ray service with 1 and 2 rollout actors, in one run, at the same samples-per-insert ratio.

    sagmcs bench system --preset small --seconds 60 [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def _rates(counters, seconds: float) -> dict[str, float]:
    return {"env_steps": counters.env_steps, "updates": counters.updates, "seconds": seconds,
            "env_steps_per_s": counters.env_steps / seconds, "updates_per_s": counters.updates / seconds}


def bench_system(cfg, seconds: float, actor_counts=(1, 2)) -> dict:
    """The serial trainer for about ``seconds`` (its episode budget is sized from a short probe),
    then the Ray service for ``seconds`` with each actor count. The replay limiter's
    samples-per-insert is set to the serial trainer's ratio (updates per episode × batch / T)."""
    from sagmcs.bench import machine_info
    from sagmcs.train.serial import train_serial, with_episodes
    from services.launcher import start_ray, train_distributed

    ln, T = cfg.learning, cfg.env.episode_length
    spi = ln.updates_per_episode * ln.batch_size / T
    cfg = replace(cfg, replay=replace(cfg.replay, samples_per_insert=spi),
                  eval=replace(cfg.eval, interval_updates=10 ** 9))
    report = {"preset": cfg.preset, **machine_info(), "samples_per_insert": spi, "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        E = cfg.services.envs_per_actor
        probe_episodes = max(E, cfg.replay.min_size // T + 2 * E)
        start = time.monotonic()
        train_serial(with_episodes(cfg, probe_episodes), Path(tmp) / "probe")
        per_episode = (time.monotonic() - start) / probe_episodes
        episodes = max(probe_episodes, int(seconds / max(per_episode, 1e-6)) // E * E)
        start = time.monotonic()
        result = train_serial(with_episodes(cfg, episodes), Path(tmp) / "serial")
        report["runs"].append({"mode": "serial", **_rates(result.counters, time.monotonic() - start)})
        started = start_ray()
        try:
            for n in actor_counts:
                start = time.monotonic()
                result = train_distributed(cfg, Path(tmp) / f"ray{n}", num_actors=n,
                                           num_shards=min(n, 2), duration=seconds)
                report["runs"].append({"mode": f"ray, {n} actor{'s' if n > 1 else ''}",
                                       "actors": n, **_rates(result.counters, time.monotonic() - start)})
        finally:
            if started:
                import ray
                ray.shutdown()
    serial = report["runs"][0]["env_steps_per_s"]
    for run in report["runs"]:
        run["speedup_vs_serial"] = run["env_steps_per_s"] / serial
    return report


def main(argv: list[str]) -> int:
    from sagmcs.cli.common import add_config_args, config_from_args, console
    from sagmcs.config import ConfigError

    p = argparse.ArgumentParser(prog="sagmcs bench system", description=__doc__.splitlines()[0])
    add_config_args(p)
    p.add_argument("--seconds", type=float, default=60.0, help="wall-clock per configuration")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        if args.seconds <= 0:
            raise ConfigError(f"--seconds: expected > 0, got {args.seconds}")
        report = bench_system(config_from_args(args), args.seconds)
    except (ConfigError, ValueError) as exc:
        print(f"sagmcs bench system: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
        return 0
    from rich.table import Table
    table = Table(title=f"system benchmark, preset {report['preset']}, samples per insert "
                        f"{report['samples_per_insert']:.2f} (commit {report['commit']})")
    for col in ("mode", "env steps/s", "updates/s", "× serial env steps/s", "seconds"):
        table.add_column(col, justify="right")
    for r in report["runs"]:
        table.add_row(r["mode"], f"{r['env_steps_per_s']:,.0f}", f"{r['updates_per_s']:.1f}",
                      f"{r['speedup_vs_serial']:.2f}", f"{r['seconds']:.0f}")
    console().print(table)
    return 0
