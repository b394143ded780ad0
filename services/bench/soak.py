"""``sagmcs bench soak``: a long distributed run that samples every component's resident memory
(RSS, and its private part: RSS less the shared pages, such as the Ray object store's mapping
that a process has touched) and the Ray object store's use at a fixed interval, then reports
each one's growth per hour (a least-squares slope over the second half, once the replay has
filled) and a figure.

    sagmcs bench soak --preset small --minutes 30 [--interval 60] [--plot soak.png] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

MiB = 1024 ** 2


def object_store_mib() -> float | None:
    """Bytes in the local node's plasma store, as `ray memory --stats-only` reports them."""
    try:
        import ray
        from ray._private.internal_api import memory_summary
        text = memory_summary(address=ray.get_runtime_context().gcs_address, stats_only=True)
    except Exception:          # an API that moved in another Ray version: leave the column out
        return None
    m = re.search(r"Plasma memory usage (\d+(?:\.\d+)?) MiB", text)
    return float(m.group(1)) if m else None


def memory_mib(pid: int) -> tuple[float | None, float | None]:
    """(RSS, private RSS) of ``pid`` in MiB: private = RSS less its shared resident pages
    (file-backed and shared memory, e.g. plasma's /dev/shm mapping); (None, None) once gone."""
    import psutil
    try:
        info = psutil.Process(pid).memory_info()
    except (psutil.Error, ValueError):
        return None, None
    shared = getattr(info, "shared", 0)          # Linux: RssFile + RssShmem
    return info.rss / MiB, (info.rss - shared) / MiB


class Sampler:
    """Called with every training row; every ``interval`` seconds it records the RSS of each
    component (by name: a restarted one keeps its column), of the driver, and the store's use."""

    def __init__(self, interval: float):
        self.interval, self.start = interval, time.monotonic()
        self.next_at = self.start
        self.samples: list[dict[str, Any]] = []

    def __call__(self, row: dict[str, Any]) -> None:
        now = time.monotonic()
        if now < self.next_at or not row.get("components"):
            return
        self.next_at = now + self.interval
        pids = {"driver": os.getpid()}
        pids.update((comp["name"], int(comp["pid"])) for comp in row["components"] if comp.get("pid"))
        memory = {name: memory_mib(pid) for name, pid in pids.items()}
        self.samples.append({"minutes": (now - self.start) / 60,
                             "rss_mib": {name: rss for name, (rss, _) in memory.items()},
                             "private_mib": {name: private for name, (_, private) in memory.items()},
                             "object_store_mib": object_store_mib(),
                             "replay_steps": sum((row.get("replay_size") or {}).values()),
                             "env_steps": row.get("env_steps"), "updates": row.get("updates"),
                             "restarts": (row.get("restarts") or {}).get("total", 0)})


def slope_per_hour(points: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of (minutes, MiB) points, in MiB per hour."""
    import numpy as np
    if len(points) < 2:
        return None
    t, y = np.array(points, dtype=float).T
    if np.ptp(t) == 0:
        return None
    return float(np.polyfit(t, y, 1)[0] * 60)


def series(samples: list[dict[str, Any]], key: str = "rss_mib"
           ) -> dict[str, list[tuple[float, float]]]:
    """(minutes, MiB) per component of ``key`` (rss_mib or private_mib); with rss_mib also the
    object store's use."""
    out: dict[str, list[tuple[float, float]]] = {}
    for s in samples:
        for name, value in s.get(key, {}).items():
            if value is not None:
                out.setdefault(name, []).append((s["minutes"], value))
        if key == "rss_mib" and s["object_store_mib"] is not None:
            out.setdefault("object store", []).append((s["minutes"], s["object_store_mib"]))
    return out


def summarize(samples: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per series: first, last and peak MiB, and growth per hour over the whole run, over its
    second half, and after the replay filled (from the first sample at its largest size: the
    fill itself is expected growth, within the replay's byte budget); for a process also its
    private memory's last MiB and growth after the fill (growth in RSS but not here is pages
    of shared memory, e.g. the object store's, that it touched)."""
    steps = [s.get("replay_steps", 0) for s in samples]
    full_from = next((s["minutes"] for s, n in zip(samples, steps) if n == max(steps)), None) \
        if steps and max(steps) > 0 else None

    def after_fill(points):
        return [p for p in points if full_from is not None and p[0] >= full_from]
    private = series(samples, "private_mib")
    rows = []
    for name, points in series(samples).items():
        half = [p for p in points if p[0] >= points[-1][0] / 2]
        own = private.get(name)
        rows.append({"name": name, "first_mib": points[0][1], "last_mib": points[-1][1],
                     "peak_mib": max(v for _, v in points),
                     "growth_mib_per_h": slope_per_hour(points),
                     "second_half_growth_mib_per_h": slope_per_hour(half),
                     "after_fill_growth_mib_per_h": slope_per_hour(after_fill(points)),
                     "private_last_mib": own[-1][1] if own else None,
                     "private_after_fill_growth_mib_per_h":
                         slope_per_hour(after_fill(own)) if own else None})
    return rows


def bench_soak(cfg, minutes: float, interval: float) -> dict[str, Any]:
    from sagmcs.bench import machine_info
    from sagmcs.config import with_episodes
    from services.run.launch import train_distributed

    machine = machine_info()             # the commit that runs, not HEAD at the end
    sampler = Sampler(interval)
    with tempfile.TemporaryDirectory() as tmp:
        result = train_distributed(with_episodes(cfg, 10 ** 9), Path(tmp) / "run",
                                   duration=minutes * 60, on_progress=sampler)
    replay_bytes = replay_budget(cfg)
    return {"preset": cfg.preset, **machine, "minutes": minutes, "interval_s": interval,
            "replay_budget_mib": replay_bytes / MiB, "restarts": result.restarts,
            "counters": vars(result.counters), "samples": sampler.samples,
            "summary": summarize(sampler.samples)}


def replay_budget(cfg) -> int:
    """Bytes of every shard's preallocated arrays: what the replay may grow into."""
    from sagmcs.models import recurrent_size
    from sagmcs.replay import CompactReplay
    from services.actors.replay_shard import shard_capacity
    hidden = recurrent_size(cfg.model)
    S = cfg.services.num_shards
    return S * CompactReplay(cfg.env, shard_capacity(cfg, S, hidden), hidden).nbytes()


def plot(report: dict[str, Any], path: str | Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sagmcs.files import atomic_write

    fig, ax = plt.subplots(figsize=(8, 4.5))
    private = series(report["samples"], "private_mib")
    for name, points in series(report["samples"]).items():
        t, y = zip(*points)
        line, = ax.plot(t, y, marker=".", label=name)
        if name in private:
            t, y = zip(*private[name])
            ax.plot(t, y, linestyle="--", color=line.get_color(), linewidth=0.8)
    ax.set_xlabel("minutes")
    ax.set_ylabel("MiB (RSS, dashed: private; object store: plasma use)")
    ax.set_title(f"soak, preset {report['preset']}, commit {report['commit']}")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    atomic_write(Path(path), lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sagmcs.cli.common import add_config_args, png_file, positive_float
    add_config_args(p)
    p.add_argument("--minutes", type=positive_float, default=30.0, help="length of the run")
    p.add_argument("--interval", type=positive_float, default=60.0,
                   help="seconds between memory samples")
    p.add_argument("--plot", metavar="PNG", type=png_file, help="write memory against time to this file")
    p.add_argument("--json", action="store_true")


def run(args) -> int:
    """``sagmcs bench soak`` with parsed arguments."""
    from sagmcs.cli.common import config_from_args
    from sagmcs.config import ConfigError

    try:
        report = bench_soak(config_from_args(args), args.minutes, args.interval)
        if args.plot:
            plot(report, args.plot)
    except (ConfigError, ValueError, OSError) as exc:      # OSError: an unwritable --plot
        print(f"sagmcs bench soak: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
        return 0
    print_table(report)
    return 0


def print_table(report: dict) -> None:
    """The report as the command's table on stdout."""
    from sagmcs.cli.common import print_rows

    def rate(x):
        return "–" if x is None else f"{x:+.1f}"

    def mib(x):
        return "–" if x is None else f"{x:.0f}"

    print_rows(f"soak, preset {report['preset']}, {report['minutes']:g} min, replay budget "
               f"{report['replay_budget_mib']:.0f} MiB (commit {report['commit']})",
               ("component", "first MiB", "last MiB", "peak MiB", "MiB/h", "MiB/h 2nd half",
                "MiB/h replay full", "private last MiB", "private MiB/h replay full"),
               ((r["name"], f"{r['first_mib']:.0f}", f"{r['last_mib']:.0f}",
                 f"{r['peak_mib']:.0f}", rate(r["growth_mib_per_h"]),
                 rate(r["second_half_growth_mib_per_h"]), rate(r["after_fill_growth_mib_per_h"]),
                 mib(r.get("private_last_mib")), rate(r.get("private_after_fill_growth_mib_per_h")))
                for r in report["summary"]))
