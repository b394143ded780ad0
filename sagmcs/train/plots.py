"""Learning curves from a run directory: evaluation CFE and reward against episodes."""

from __future__ import annotations

from pathlib import Path

from sagmcs.files import atomic_write
from sagmcs.train.rundir import RunDir, read_jsonl


def plot_learning_curves(run_dir: str | Path, out: str | Path,
                         references: dict[str, dict[str, dict[str, float]]] | None = None) -> Path:
    """PNG with evaluation CFE and episodic reward (mean ± std) against training episodes, the
    training batches' reward behind them, and optional horizontal reference lines (e.g. random and
    greedy summaries keyed by name)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    run = RunDir(run_dir)
    evals = run.read_evaluations()
    if not evals:
        raise ValueError(f"plot: {run.evaluations_file} holds no evaluations yet")
    training = read_jsonl(run.training_file)
    fig = Figure(figsize=(10, 4), dpi=110)
    FigureCanvasAgg(fig)
    episodes = [e["episode"] for e in evals]
    for i, (metric, label) in enumerate((("cfe", "CFE"), ("reward", "episodic reward"))):
        ax = fig.add_subplot(1, 2, i + 1)
        if metric == "reward" and training:
            ax.plot([t["episode"] for t in training], [t["train_reward"] for t in training],
                    color="0.8", lw=0.8, label="training batches (with exploration)")
        if metric == "cfe" and training:
            ax.plot([t["episode"] for t in training], [t["train_cfe"] for t in training],
                    color="0.8", lw=0.8, label="training batches (with exploration)")
        mean = [e[metric]["mean"] for e in evals]
        std = [e[metric]["std"] for e in evals]
        ax.plot(episodes, mean, color="tab:blue", lw=2, label="evaluation (fixed seeds)")
        ax.fill_between(episodes, [m - s for m, s in zip(mean, std)],
                        [m + s for m, s in zip(mean, std)], color="tab:blue", alpha=0.15)
        for (name, summary), colour in zip((references or {}).items(), ("tab:red", "tab:green")):
            ax.axhline(summary[metric]["mean"], color=colour, ls="--", lw=1.2, label=name)
        ax.set_xlabel("training episodes")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"learning curves: {Path(run_dir).name}")
    fig.tight_layout()
    return atomic_write(Path(out), lambda f: fig.savefig(f, format="png"))
