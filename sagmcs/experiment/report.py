"""``sagmcs experiment report``: every finished trial evaluated on the same held-out worlds, the
trials of a variant pooled (episodes of all its training seeds), with mean ± std, the 95 % CI and
Welch p-values against the study's first variant and against greedy (:mod:`sagmcs.compare`),
the paper's numbers beside ours, and the figures.

Held-out evaluations are cached per trial (``heldout-*.npz`` in its run directory), so a report
that was interrupted, or is re-run after more trials finished, only evaluates what is new."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np

from sagmcs.compare import COMPARE_METRICS, compare
from sagmcs.config import load_config
from sagmcs.env.metrics import DIAGNOSTIC_NAMES, METRIC_NAMES
from sagmcs.experiment.grid import Grid, Trial
from sagmcs.experiment.seeds import SEED_METRICS, marl_eval_layout, read_evaluations, seed_statistics
from sagmcs.experiment.studies import PAPER
from sagmcs.files import atomic_write

#: Metrics of the report's tables.
TABLE_METRICS = ("reward", "cfe", "coverage", "fairness", "energy", "drained_share", "collisions")


def heldout(trial: Trial, checkpoint: str, episodes: int, seed: int,
            dropout: float | None, on_step: Callable[[int], None] | None = None
            ) -> dict[str, np.ndarray]:
    """Per-episode metrics of the trial's ``checkpoint`` (best or latest) on the held-out seeds;
    cached in the trial's directory."""
    from sagmcs.train import checkpoint as ckpt
    from sagmcs.train.builder import evaluate_network
    tag = "own" if dropout is None else f"{dropout:g}"
    cache = trial.path / f"heldout-{checkpoint}-{episodes}x{seed}-p{tag}.npz"
    if cache.is_file():
        with np.load(cache) as data:
            return {k: data[k] for k in data.files}
    cfg, payload = ckpt.load_checkpoint(trial.path / "checkpoints" / f"{checkpoint}.pt",
                                        expect=trial.config)
    learner = payload["learner"]
    result = evaluate_network(trial.config, ckpt.policy_state(payload),
                              float(learner.get("alpha", 0.1)), episodes, seed, dropout=dropout,
                              on_step=on_step)
    atomic_write(cache, lambda f: np.savez(f, **result))
    return result


def reference(grid: Grid, name: str, episodes: int, seed: int, dropout: float | None,
              on_step=None) -> dict[str, np.ndarray]:
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy
    cfg = load_config(grid.preset, list(grid.sets))
    return evaluate_policy(cfg, lambda env: make_policy(name, env, seed=seed), episodes, seed,
                           dropout=dropout, on_step=on_step)


def pooled_table(by_variant: dict[str, list[tuple[int, dict[str, np.ndarray]]]],
                 references: list[tuple[str, dict[str, np.ndarray]]]) -> dict[str, Any]:
    """{"rows": compare() over the variants (the episodes of all their seeds pooled) and the
    references, "per_seed": each variant's per-seed means, "across_seeds": per variant and
    metric the IQM over seeds with its bootstrap interval (:func:`seed_statistics`)}."""
    runs = [(label, {k: np.concatenate([r[k] for _, r in results])
                     for k in METRIC_NAMES + DIAGNOSTIC_NAMES})
            for label, results in by_variant.items()] + list(references)
    per_seed = {label: [{"seed": seed, **{k: float(np.mean(r[k])) for k in TABLE_METRICS}}
                        for seed, r in results]
                for label, results in by_variant.items()}
    across = {label: {k: seed_statistics(s[k] for s in seeds) for k in SEED_METRICS}
              for label, seeds in per_seed.items()}
    return {"rows": compare(runs, COMPARE_METRICS) if runs else [], "per_seed": per_seed,
            "across_seeds": across}


def build_report(grid: Grid, episodes: int = 128, seed: int = 2026, checkpoint: str = "best",
                 on_step=None, on_label=None) -> dict[str, Any]:
    """The report's data: per eval dropout, one compare() table over the variants with at least
    one finished trial (pooled over seeds) and the reference policies; per variant the per-seed
    means; the paper's numbers."""
    finished = [t for t in grid.trials() if t.status().state == "done"]
    variants = [v for v in grid.study.variants if any(t.variant == v for t in finished)]
    tables = []
    for dropout in grid.study.eval_dropouts:
        by_variant = {}
        for v in variants:
            if on_label:
                on_label(f"{v.label} (p={'own' if dropout is None else dropout})")
            by_variant[v.label] = [(t.seed, heldout(t, checkpoint, episodes, seed, dropout, on_step))
                                   for t in finished if t.variant == v]
        refs = []
        for name in grid.study.references:
            if on_label:
                on_label(name)
            refs.append((name, reference(grid, name, episodes, seed, dropout, on_step)))
        tables.append({"eval_dropout": dropout, **pooled_table(by_variant, refs)})
    return {**grid.manifest(), "title": grid.study.title, "episodes": episodes, "seed": seed,
            "checkpoint": checkpoint,
            "trials": {t.name: vars(t.status()) for t in grid.trials()},
            "variants": [{"name": v.name, "label": v.label, "x": v.x} for v in variants],
            "tables": tables, "paper": PAPER.get(grid.study.name)}


def marl_eval_export(grid: Grid, episodes: int, seed: int, checkpoint: str) -> dict[str, Any]:
    """The finished trials' held-out episodes (from the report's cache) and validation curves in
    marl-eval's JSON layout: environment "sagmcs", task the preset, one algorithm a variant."""
    finished = [t for t in grid.trials() if t.status().state == "done"]
    runs: dict[str, list] = {}
    for t in finished:
        runs.setdefault(t.variant.label, []).append(
            (t.seed, heldout(t, checkpoint, episodes, seed, None), read_evaluations(t.path)))
    return marl_eval_layout("sagmcs", str(grid.preset), runs)


def _cell(m: dict[str, Any], p_key: str = "p_vs_first") -> str:
    text = f"{m['mean']:.3f} ± {m['std']:.3f} [{m['ci95'][0]:.3f}, {m['ci95'][1]:.3f}]"
    p = m.get(p_key)
    return text if p is None else f"{text}, p {p:.2g}"


def _interval(stat: dict[str, Any], fmt: str) -> str:
    """``[low, high]`` of a seed statistic; one seed has none (NaN in the JSON): said so."""
    low, high = stat["ci95"]
    if np.isnan(low) or np.isnan(high):
        return "(one seed: no interval)"
    return f"[{low:{fmt}}, {high:{fmt}}]"


def to_markdown(report: dict[str, Any]) -> str:
    """report.md: the tables (ours, then the paper's), per-seed means and the trial states."""
    lines = [f"# {report['title']}", "",
             f"Preset `{report['preset']}`, {report['seeds']} training seed(s) per variant, "
             f"`{report['checkpoint']}.pt` of each trial, {report['episodes']} held-out episodes "
             f"(seed {report['seed']}) per trial, episodes of a variant's seeds pooled. "
             "Cells: mean ± std [95 % CI of the mean], p: Welch's t-test against the first row "
             "(report.json also has p against greedy).", ""]
    for table in report["tables"]:
        p = table["eval_dropout"]
        lines += [f"## Evaluated at comm dropout {'of the trial' if p is None else p}", "",
                  "| policy | " + " | ".join(TABLE_METRICS) + " |",
                  "|---" * (len(TABLE_METRICS) + 1) + "|"]
        for row in table["rows"]:
            lines.append(f"| {row['policy']} | " + " | ".join(
                _cell(row["metrics"][k]) for k in TABLE_METRICS) + " |")
        lines += ["", "Per training seed (means):", ""]
        for label, seeds in table["per_seed"].items():
            lines.append(f"- {label}: " + "; ".join(
                f"seed {s['seed']}: CFE {s['cfe']:.3f}, reward {s['reward']:.0f}" for s in seeds))
        if table.get("across_seeds"):
            lines += ["", "Across training seeds (interquartile mean of the per-seed means, "
                      "[95 % stratified-bootstrap interval over seeds]):", "",
                      "| variant | seeds | CFE IQM | reward IQM |", "|---|---|---|---|"]
            for label, cells in table["across_seeds"].items():
                cfe, reward = cells["cfe"], cells["reward"]
                lines.append(f"| {label} | {cfe['n']} | {cfe['iqm']:.3f} {_interval(cfe, '.3f')} | "
                             f"{reward['iqm']:.0f} {_interval(reward, '.0f')} |")
        lines.append("")
    if report.get("paper"):
        names = sorted({k for row in report["paper"].values() for k in row},
                       key=list(METRIC_NAMES).index)
        lines += ["## The paper's numbers (its world at scale 1, 1,000 episodes)", "",
                  "| policy | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for label, cells in report["paper"].items():
            lines.append(f"| {label} | " + " | ".join(
                f"{cells[k][0]:g} ± {cells[k][1]:g}" if k in cells else "–" for k in names) + " |")
        lines.append("")
    lines += ["## Trials", "", "| trial | state | episodes | best validation CFE |",
              "|---|---|---|---|"]
    for name, s in report["trials"].items():
        best = "–" if s["best_cfe"] is None else f"{s['best_cfe']:.3f}"
        lines.append(f"| {name} | {s['state']} | {s['episodes']}/{s['total']} | {best} |")
    return "\n".join(lines) + "\n"


def write_figures(report: dict[str, Any], out: Path, stem: str = "report") -> list[Path]:
    """Bar charts with 95 % CIs (tables), or reward and CFE against the eval dropout (Figure 6)
    or against the scale factor (Figure 7)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, metric in zip(axes, ("reward", "cfe")):
        if report["figure"] == "bars":
            rows = report["tables"][0]["rows"]
            means = [r["metrics"][metric]["mean"] for r in rows]
            err = [r["metrics"][metric]["mean"] - r["metrics"][metric]["ci95"][0] for r in rows]
            ax.bar([r["policy"] for r in rows], means, yerr=err, capsize=4, color="tab:blue")
            ax.tick_params(axis="x", rotation=30)
        else:
            _curves(ax, report, metric)
        ax.set_title(metric)
    fig.suptitle(report["title"], fontsize=10)
    fig.tight_layout()
    path = out / f"{stem}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def _curves(ax, report: dict[str, Any], metric: str) -> None:
    if report["figure"] == "dropout":
        labels = [r["policy"] for r in report["tables"][0]["rows"]]
        xs = [t["eval_dropout"] for t in report["tables"]]
        for i, label in enumerate(labels):
            cells = [t["rows"][i]["metrics"][metric] for t in report["tables"]]
            _line(ax, xs, cells, label)
        ax.set_xlabel("comm dropout at evaluation")
    else:                                 # scale: one line per encoder, x = the scale factor
        rows = {r["policy"]: r for r in report["tables"][0]["rows"]}
        for encoder in ("CNN", "linear"):
            points = sorted((v["x"], rows[v["label"]]["metrics"][metric]) for v in report["variants"]
                            if v["label"].startswith(encoder))
            if points:
                _line(ax, [p[0] for p in points], [p[1] for p in points], encoder)
        ax.set_xlabel("scale factor s")
    ax.legend(fontsize=8)


def _line(ax, xs, cells, label) -> None:
    means = np.array([c["mean"] for c in cells])
    low = np.array([c["ci95"][0] for c in cells])
    high = np.array([c["ci95"][1] for c in cells])
    ax.plot(xs, means, marker="o", label=label)
    ax.fill_between(xs, low, high, alpha=0.2)


def write_report(grid: Grid, report: dict[str, Any]) -> list[Path]:
    """report.json, report.md and report.png in the experiment directory (report-latest.* for
    the latest.pt policies), each written atomically."""
    report = {**report, "figure": grid.study.figure}
    out = grid.path
    stem = "report" if report["checkpoint"] == "best" else f"report-{report['checkpoint']}"
    atomic_write(out / f"{stem}.json", lambda f: f.write(json.dumps(report, indent=1).encode()))
    atomic_write(out / f"{stem}.md", lambda f: f.write(to_markdown(report).encode()))
    return [out / f"{stem}.json", out / f"{stem}.md", *write_figures(report, out, stem)]


__all__ = ["build_report", "write_report", "to_markdown", "heldout", "reference",
           "marl_eval_export"]
