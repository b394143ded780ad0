"""Learning curves from run directories: evaluation CFE, episodic reward, the drained share and
station visits against training episodes."""

from __future__ import annotations

from pathlib import Path

from sagmcs.files import atomic_write
from sagmcs.train.rundir import RunDir, read_jsonl

PANELS = (("cfe", "CFE"), ("reward", "episodic reward"),
          ("drained_share", "share of UAV-steps drained"),
          ("station_visits", "station visits per UAV-episode"))
#: Panels drawn only when every run's evaluations record them (older runs lack them).
DIAGNOSTICS = ("drained_share", "station_visits")
#: One per run (red and green are the references'); past eight runs the colours repeat dotted.
COLOURS = ("tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
           "tab:cyan", "tab:gray")


def plot_learning_curves(run_dirs: str | Path | list[str | Path], out: str | Path,
                         references: dict[str, dict[str, dict[str, float]]] | None = None) -> Path:
    """PNG with evaluation metrics (mean, and ± std for a single run) against training episodes,
    one curve per run directory, the training batches behind a single run, and optional
    horizontal reference lines (e.g. random and greedy summaries keyed by name). The drained-share
    and station-visit panels appear when the evaluations record them (a policy stuck hovering
    near the stations shows as visits that keep climbing while CFE stalls), four panels as a
    2 × 2 grid."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dirs = [run_dirs] if isinstance(run_dirs, (str, Path)) else list(run_dirs)
    runs = []
    for d in dirs:
        if not Path(d).is_dir():
            raise ValueError(f"plot: no such run directory {d}")
        evals = RunDir(d).read_evaluations()
        if not evals:
            raise ValueError(f"plot: {RunDir(d).evaluations_file} holds no evaluations yet")
        runs.append((Path(d).name, evals, read_jsonl(RunDir(d).training_file)))
    panels = [p for p in PANELS if p[0] not in DIAGNOSTICS
              or all(p[0] in evals[-1] for _, evals, _ in runs)]
    rows = 2 if len(panels) == 4 else 1
    cols = len(panels) // rows
    fig = Figure(figsize=(5 * cols, 4 * rows), dpi=110)
    FigureCanvasAgg(fig)
    single = len(runs) == 1
    for i, (metric, label) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        for j, (name, evals, training) in enumerate(runs):
            colour, style = COLOURS[j % len(COLOURS)], ("-", ":")[j // len(COLOURS) % 2]
            train_key = {"cfe": "train_cfe", "reward": "train_reward"}.get(metric)
            if single and training and train_key:
                ax.plot([t["episode"] for t in training], [t[train_key] for t in training],
                        color="0.8", lw=0.8, label="training batches (with exploration)")
            points = [(e["episode"], e[metric]["mean"], e[metric]["std"]) for e in evals
                      if metric in e]
            episodes, mean, std = (list(v) for v in zip(*points))
            ax.plot(episodes, mean, color=colour, ls=style, lw=2 if single else 1.4,
                    label="evaluation (fixed seeds)" if single else name)
            if single:
                ax.fill_between(episodes, [m - s for m, s in zip(mean, std)],
                                [m + s for m, s in zip(mean, std)], color=colour, alpha=0.15)
        for (name, summary), colour in zip((references or {}).items(), ("tab:red", "tab:green")):
            if metric in summary:
                ax.axhline(summary[metric]["mean"], color=colour, ls="--", lw=1.2, label=name)
        ax.set_xlabel("training episodes")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    title = runs[0][0] if single else f"{len(runs)} runs"
    fig.suptitle(f"learning curves: {title}")
    fig.tight_layout()
    return atomic_write(Path(out), lambda f: fig.savefig(f, format="png"))
