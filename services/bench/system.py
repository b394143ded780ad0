"""``sagmcs bench system``: end-to-end env steps/s and updates/s of the serial trainer and of the
Ray service with 1 and 2 rollout actors, in one run, at the same samples-per-insert ratio.

    sagmcs bench system --preset small --seconds 60 [--repeats 3] [--json]

With ``--repeats N`` the modes alternate N times (serial, Ray…, serial, Ray…): each Ray run is
compared with the serial run of its own round, and the summary gives the median and range of
those ratios, which a machine whose speed drifts needs more than one run's figure.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


class _Rows:
    """Collects the trainer's progress rows with their arrival times. Rates are measured over the
    second half of the training loop, in both modes alike: set-up, Ray start-up, the replay's
    warm-up (acting before ``min_size``, the rate limiter's error buffer) and the final evaluation
    are left out."""

    def __init__(self):
        self.rows: list[tuple[float, dict]] = []

    def __call__(self, row: dict) -> None:
        # the distributed run's final row comes after the learner's drain and checkpoint, past
        # the acting the rates measure
        if row.get("env_steps_per_s") is not None and not row.get("final"):
            self.rows.append((time.monotonic(), row))

    def rates(self, seconds: float) -> dict[str, float]:
        (t0, _), (t1, last) = self.rows[0], self.rows[-1]
        if len(self.rows) < 3:            # too short to split: the trainer's own loop rates
            return {"env_steps": last["env_steps"], "updates": last["updates"],
                    "seconds": seconds, "window_s": 0.0,
                    "env_steps_per_s": last["env_steps_per_s"], "updates_per_s": last["updates_per_s"]}
        earlier = self.rows[:-1]
        mid_time, mid = next((x for x in earlier if x[0] >= (t0 + t1) / 2), earlier[-1])
        window = max(t1 - mid_time, 1e-9)
        updates = last["updates"] - mid["updates"]
        out = {"env_steps": last["env_steps"], "updates": last["updates"], "seconds": seconds,
               "window_s": window, "env_steps_per_s": (last["env_steps"] - mid["env_steps"]) / window,
               "updates_per_s": updates / window}
        if "learner_update_s" in last:      # the Ray learner's own timing (None: no update then)
            busy = last["learner_update_s"] - mid["learner_update_s"]
            # the learner's own count: the run's can be ahead of its timings (a checkpoint)
            timed = (last["learner_updates"] - mid.get("learner_updates", 0)
                     if "learner_updates" in last else updates)
            out["learner_ms_per_update"] = 1e3 * busy / timed if timed > 0 else None
            out["learner_busy"] = busy / window
            ran = last.get("learner_update_cpu_s", 0.0) - mid.get("learner_update_cpu_s", 0.0)
            out["learner_cpu_share"] = ran / busy if busy > 0 else None
            for key in ("targets_from_shards", "targets_ahead"):     # shares of those updates
                given = last.get(f"learner_{key}", 0) - mid.get(f"learner_{key}", 0)
                out[key] = given / timed if timed > 0 else None
        return out


def bench_system(cfg, seconds: float, actor_counts=(1, 2), repeats: int = 1,
                 on_run=None) -> dict:
    """``repeats`` rounds of: the serial trainer for about ``seconds`` (its episode budget is
    sized once, from a short probe), then the Ray service for ``seconds`` with each actor count,
    on a local cluster started for the round (none runs beside the serial trainer). The replay
    limiter's samples-per-insert is replay.samples_per_insert, the ratio the serial trainer obeys
    too. Each Ray run's ``speedup_vs_serial`` is against its round's serial run; ``on_run`` gets
    each run's row as it ends."""
    from sagmcs.bench import machine_info
    from sagmcs.config import with_episodes
    from sagmcs.train.serial import train_serial
    from services.run.launch import start_ray, train_distributed

    T = cfg.env.episode_length
    spi = cfg.replay.samples_per_insert
    cfg = replace(cfg, eval=replace(cfg.eval, interval_updates=10 ** 9))
    report = {"preset": cfg.preset, **machine_info(), "samples_per_insert": spi,
              "num_learners": cfg.services.num_learners,
              "repeats": repeats, "runs": []}

    def add(run: dict) -> None:
        report["runs"].append(run)
        if on_run is not None:
            on_run(run)

    with tempfile.TemporaryDirectory() as tmp:
        E = cfg.services.envs_per_actor
        probe_episodes = max(E, cfg.replay.min_size // T + 2 * E)
        probe = _Rows()
        train_serial(with_episodes(cfg, probe_episodes), Path(tmp) / "probe", on_progress=probe)
        per_episode = T / max(probe.rows[-1][1]["env_steps_per_s"], 1e-6)
        episodes = max(probe_episodes, int(seconds / per_episode) // E * E)
        for repeat in range(1, repeats + 1):
            start, rows = time.monotonic(), _Rows()
            train_serial(with_episodes(cfg, episodes), Path(tmp) / f"serial{repeat}",
                         on_progress=rows)
            serial = {"mode": "serial", "repeat": repeat, **rows.rates(time.monotonic() - start),
                      "speedup_vs_serial": 1.0, "updates_vs_serial": 1.0}
            serial["window_samples_per_insert"] = _window_ratio(serial, cfg.learning.batch_size)
            add(serial)
            started = start_ray()
            try:
                for n in actor_counts:
                    start, rows = time.monotonic(), _Rows()
                    layout = replace(cfg.services, num_actors=n, num_shards=min(n, 2))
                    train_distributed(replace(cfg, services=layout), Path(tmp) / f"ray{n}-{repeat}",
                                      duration=seconds, on_progress=rows)
                    run = {"mode": f"ray, {n} actor{'s' if n > 1 else ''}", "actors": n,
                           "repeat": repeat, **rows.rates(time.monotonic() - start)}
                    run["speedup_vs_serial"] = run["env_steps_per_s"] / serial["env_steps_per_s"]
                    run["updates_vs_serial"] = run["updates_per_s"] / max(serial["updates_per_s"], 1e-9)
                    run["window_samples_per_insert"] = _window_ratio(run, cfg.learning.batch_size)
                    add(run)
            finally:
                if started:
                    import ray
                    ray.shutdown()
    report["summary"] = summarize(report["runs"])
    return report


def _window_ratio(run: dict, batch_size: int) -> float | None:
    """Samples per inserted step in the measured window (transitions sampled / env steps): the
    configured ratio once the limiter's error buffer is full; below it while actors still fill it,
    which makes the env-steps ratio flatter the Ray run (its updates ratio does not)."""
    if run["env_steps_per_s"] <= 0:
        return None
    return run["updates_per_s"] * batch_size / run["env_steps_per_s"]


def summarize(runs: list[dict]) -> list[dict]:
    """Per mode, in order of first appearance: the median env steps/s and updates/s over its
    runs, the median, lowest and highest ratio of each to the serial run of the same round and,
    from two rounds up, the geometric mean of those ratios with its 95 % confidence interval
    (Student's t on their logarithms: rounds are paired, so a machine's drift between rounds
    cancels). ``speedup_*`` are of env steps/s, ``updates_*`` of updates/s."""
    out = []
    for mode in dict.fromkeys(r["mode"] for r in runs):
        mine = [r for r in runs if r["mode"] == mode]
        row = {"mode": mode, "runs": len(mine),
               "env_steps_per_s": statistics.median(r["env_steps_per_s"] for r in mine),
               "updates_per_s": statistics.median(r["updates_per_s"] for r in mine)}
        for key, name in (("speedup_vs_serial", "speedup"), ("updates_vs_serial", "updates")):
            ratios = [r[key] for r in mine]
            row.update({key: statistics.median(ratios), f"{name}_min": min(ratios),
                        f"{name}_max": max(ratios), **ratio_interval(ratios, name)})
        out.append(row)
    return out


def ratio_interval(ratios: list[float], name: str = "speedup") -> dict[str, float]:
    """The geometric mean of ``ratios`` and its 95 % t-interval, as ``{name}_geomean`` and
    ``{name}_ci95`` (none for a single ratio, or when a run made no progress in its window)."""
    import math

    from scipy import stats
    if len(ratios) < 2 or min(ratios) <= 0:
        return {}
    logs = [math.log(x) for x in ratios]
    mean, spread = statistics.fmean(logs), statistics.stdev(logs) / math.sqrt(len(logs))
    half = stats.t.ppf(0.975, len(logs) - 1) * spread
    return {f"{name}_geomean": math.exp(mean), f"{name}_ci95": [math.exp(mean - half),
                                                                 math.exp(mean + half)]}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sagmcs.cli.common import add_config_args, positive_float, positive_int
    add_config_args(p)
    p.add_argument("--seconds", type=positive_float, default=60.0,
                   help="wall-clock per configuration")
    p.add_argument("--actors", type=positive_int, nargs="+", default=[1, 2], metavar="N",
                   help="rollout-actor counts to run (default: 1 2)")
    p.add_argument("--repeats", type=positive_int, default=1, metavar="N",
                   help="rounds of all modes, alternated (default 1); the summary gives the median "
                        "and range of each Ray run's ratio to its round's serial run")
    p.add_argument("--num-learners", type=positive_int, metavar="N",
                   help="the Ray runs' learner group size (services.num_learners; the serial "
                        "trainer has one learner)")
    p.add_argument("--json", action="store_true")


def main(argv: list[str]) -> int:
    from sagmcs.cli.common import OneLineParser
    p = OneLineParser(prog="sagmcs bench system", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


def run(args) -> int:
    """``sagmcs bench system`` with parsed arguments."""
    from sagmcs.cli.common import config_from_args
    from sagmcs.config import ConfigError

    if getattr(args, "num_learners", None):
        args.set = (args.set or []) + [f"services.num_learners={args.num_learners}"]
    try:
        report = bench_system(config_from_args(args), args.seconds, tuple(args.actors),
                              args.repeats, on_run=lambda r: print(
                                  f"round {r['repeat']}/{args.repeats}: {r['mode']}: "
                                  f"{r['env_steps_per_s']:,.0f} env steps/s, "
                                  f"{r['updates_per_s']:.1f} updates/s", file=sys.stderr))
    except (ConfigError, ValueError) as exc:
        print(f"sagmcs bench system: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
        return 0
    print_table(report)
    return 0


def print_table(report: dict) -> None:
    """The report as the command's table on stdout."""
    from sagmcs.cli.common import print_rows

    def learner(r):
        if r.get("learner_ms_per_update") is None:
            return "–"
        return f"{r['learner_ms_per_update']:.0f} ({r['learner_busy']:.0%})"

    rounds = report.get("repeats", 1) > 1
    print_rows(f"system benchmark, preset {report['preset']}, samples per insert "
               f"{report['samples_per_insert']:.2f} (commit {report['commit']})",
               (*(("round",) if rounds else ()), "mode", "env steps/s", "updates/s",
                "× serial\nenv steps/s", "× serial\nupdates/s", "samples per\ninsert (window)",
                "learner ms/\nupdate (busy)", "seconds"),
               ((*((str(r["repeat"]),) if rounds else ()), r["mode"],
                 f"{r['env_steps_per_s']:,.0f}", f"{r['updates_per_s']:.1f}",
                 f"{r['speedup_vs_serial']:.2f}", f"{r['updates_vs_serial']:.2f}",
                 _number(r.get("window_samples_per_insert")), learner(r), f"{r['seconds']:.0f}")
                for r in report["runs"]))
    if rounds:
        print_rows(f"median of {report['repeats']} rounds (each Ray run against its round's "
                   "serial run)",
                   ("mode", "env steps/s", "updates/s", "× serial env steps/s\n(min–max)",
                    "geometric mean\n(95 % CI)", "× serial updates/s\n(min–max)",
                    "geometric mean\n(95 % CI)"),
                   ((r["mode"], f"{r['env_steps_per_s']:,.0f}", f"{r['updates_per_s']:.1f}",
                     _range(r, "speedup_vs_serial", "speedup"), _interval(r, "speedup"),
                     _range(r, "updates_vs_serial", "updates"), _interval(r, "updates"))
                    for r in report["summary"]))


def _number(x) -> str:
    return "–" if x is None else f"{x:.2f}"


def _range(row: dict, key: str, name: str) -> str:
    return f"{row[key]:.2f} ({row[f'{name}_min']:.2f}–{row[f'{name}_max']:.2f})"


def _interval(row: dict, name: str) -> str:
    if f"{name}_ci95" not in row or row["mode"] == "serial":
        return "–"
    lo, hi = row[f"{name}_ci95"]
    return f"{row[f'{name}_geomean']:.2f} ({lo:.2f}–{hi:.2f})"
