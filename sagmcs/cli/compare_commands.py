"""``sagmcs compare`` (policies on the same held-out worlds, with statistics) and
``sagmcs export`` (a checkpoint's policy as a weights-only file)."""

from __future__ import annotations

import json
from dataclasses import replace

from sagmcs.cli.common import UsageError, console


#: --shield: the model.action_shield values each checkpoint is evaluated with (None: its own).
SHIELD_CHOICES = {None: (None,), "on": (True,), "off": (False,), "both": (False, True)}


def _label(path: str, taken: set[str], suffix: str = "") -> str:
    """A short name: the run directory, ``run/best`` for run/checkpoints/best.pt, or the stem,
    then ``suffix``."""
    from pathlib import Path
    p = Path(path)
    if p.is_dir():
        name = p.resolve().name
    elif p.suffix.lower() == ".onnx":              # beside its torch file's label
        name = p.name
    elif p.parent.name == "checkpoints":
        name = f"{p.parent.parent.resolve().name}/{p.stem}"
    else:
        name = p.stem
    name += suffix
    label, i = name, 2
    while label in taken:
        label, i = f"{name} #{i}", i + 1
    return label


def _policies(args):
    """[(label, config, payload or None, reference policy name or None)] in the given order,
    all on the world config of the first checkpoint (or of --preset/--config/--set)."""
    from sagmcs.config import load_config
    checkpoints = args.checkpoint or []
    if not checkpoints and not args.policy:
        raise UsageError("compare: give at least one --checkpoint PATH or --policy random|greedy")
    if not checkpoints and not (args.preset or args.config or args.set):
        raise UsageError("compare: give --preset (or --config) when comparing reference policies only")
    if checkpoints:
        from sagmcs.deploy.onnx_policy import load_policy   # a .pt or .onnx file (torch)
    loaded = [(path, *load_policy(path)) for path in checkpoints]
    if args.preset or args.config or args.set:
        base = load_config(args.config or args.preset or (loaded[0][1] if loaded else "paper"),
                           args.set or [])
    else:
        base = loaded[0][1]
    out, taken = [], set()
    for path, stored, _ in loaded:
        # the shield acts on the network's output: one load serves every --shield variant
        _, payload = load_policy(path, expect=replace(base, model=stored.model))
        for shield in SHIELD_CHOICES[args.shield]:
            model = stored.model if shield is None else replace(stored.model, action_shield=shield)
            cfg = replace(base, model=model, learning=stored.learning)
            label = _label(path, taken, " +shield" if shield else "")
            taken.add(label)
            out.append((label, cfg, payload, None))
    for name in args.policy or []:
        if name in taken:
            raise UsageError(f"--policy: {name} given twice")
        taken.add(name)
        out.append((name, base, None, name))
    return base, out


def cmd_compare(args) -> int:
    from sagmcs.cli.common import dropout_list
    from sagmcs.seeds import check_eval_seed, eval_batches

    check_eval_seed(args.seed, eval_batches(args.episodes))      # bad input first, before torch
    dropouts = dropout_list(args.dropout)
    base, policies = _policies(args)

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from sagmcs.compare import COMPARE_METRICS, compare
    steps = len(dropouts) * len(policies) * args.episodes * base.env.episode_length
    columns = (TextColumn("[bold]compare[/] {task.fields[policy]}"), BarColumn(),
               MofNCompleteColumn(), TextColumn("env steps"), TimeElapsedColumn())
    tables = []          # (comm dropout, rows): the same worlds for every policy at each
    with Progress(*columns, console=console(stderr=True), disable=args.json) as progress:
        task = progress.add_task("compare", total=steps, policy="")
        for p in dropouts:
            dropout = base.env.comm_dropout if p is None else p
            runs = _evaluate_all(policies, args, p, progress, task,
                                 f" (dropout {dropout:g})" if len(dropouts) > 1 else "")
            tables.append((dropout, compare(runs)))
    if args.json:
        head = {"preset": base.preset, "episodes": args.episodes, "seed": args.seed}
        if len(tables) == 1:
            (dropout, rows), = tables
            print(json.dumps({**head, "comm_dropout": dropout, "policies": rows}))
        else:
            print(json.dumps({**head, "comparisons": [{"comm_dropout": d, "policies": rows}
                                                      for d, rows in tables]}))
        return 0
    for dropout, rows in tables:
        count = "1 policy" if len(rows) == 1 else f"{len(rows)} policies"
        console().print(_table(f"{count} on {base.preset}, {args.episodes} held-out "
                               f"episodes (seed {args.seed}), comm dropout {dropout:g}",
                               rows, COMPARE_METRICS))
    first = tables[0][1][0]["policy"]
    console().print(f"mean±std, [95 % CI of the mean: t for the reward, a percentile bootstrap for "
                    f"the rest, which cannot go below 0], p: Welch's t-test against {first} "
                    "(--json also has each p-value against greedy)")
    return 0


def _evaluate_all(policies, args, dropout, progress, task, note: str):
    """(label, per-episode results) of every policy on the same ``args.episodes`` worlds."""
    from sagmcs.deploy.onnx_policy import evaluate_loaded
    from sagmcs.policies import make_policy
    from sagmcs.rollout import evaluate_policy
    advance = lambda n: progress.advance(task, n)  # noqa: E731
    runs = []
    for label, cfg, payload, name in policies:
        progress.update(task, policy=label + note)
        if payload is None:
            result = evaluate_policy(cfg, lambda env, n=name: make_policy(n, env, seed=args.seed),
                                     args.episodes, seed=args.seed, dropout=dropout,
                                     on_step=advance)
        else:
            result = evaluate_loaded(cfg, payload, args.episodes, args.seed, dropout=dropout,
                                     on_step=advance)
        runs.append((label, result))
    return runs


#: Column headings of the compare table (short, so that 8 metrics fit 120 columns).
HEADINGS = {"cfe": "CFE", "drained_share": "drained", "station_visits": "visits"}


def _table(title: str, rows, metrics):
    """mean±std, [95 % CI] and p of each metric, without spaces, in 120 columns for 8 metrics;
    a long policy label folds onto the next lines of its row."""
    from rich import box
    from rich.table import Table
    table = Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 1), show_edge=False, pad_edge=False)
    table.add_column("policy", min_width=8, max_width=14, overflow="fold")
    for name in metrics:
        table.add_column(HEADINGS.get(name, name), justify="right", no_wrap=True)
    for row in rows:
        cells = []
        for name in metrics:
            m = row["metrics"][name]
            mean, std, (lo, hi) = m["mean"], m["std"], m["ci95"]
            if name == "reward":
                text = f"{mean:.0f}±{std:.0f}\n[{lo:.0f},{hi:.0f}]"
            else:
                text = f"{mean:.3f}±{std:.3f}\n[{lo:.2f},{hi:.2f}]"
            if m["p_vs_first"] is not None:
                text += f"\np {m['p_vs_first']:.2g}"
            cells.append(text)
        table.add_row(row["policy"], *cells)
    return table


def cmd_export(args) -> int:
    from pathlib import Path

    from sagmcs.deploy import is_onnx
    if is_onnx(args.checkpoint):
        raise UsageError(f"--checkpoint: {args.checkpoint} is an ONNX file; export reads a "
                         "checkpoint, run directory or policy .pt file")
    if not Path(args.checkpoint).exists():
        raise UsageError(f"--checkpoint: no such file or run directory {args.checkpoint}")
    if (args.format == "onnx") != is_onnx(args.out):   # files are told apart by their suffix
        raise UsageError(f"--out: {args.out} must end in .onnx for --format onnx" if args.format
                         == "onnx" else f"--out: {args.out} ends in .onnx; pass --format onnx "
                         "for an ONNX file, or name the policy file .pt")
    if Path(args.out).exists() and not args.force:
        raise UsageError(f"--out: {args.out} exists; pass --force to replace it")
    card = {}
    if args.card:
        try:
            card = json.loads(open(args.card).read())
        except (OSError, ValueError) as exc:
            raise UsageError(f"--card: cannot read a JSON object from {args.card} ({exc})") from None
        if not isinstance(card, dict):
            raise UsageError(f"--card: {args.card} must hold a JSON object")
    shield = None if args.shield is None else args.shield == "on"
    if args.format == "onnx":                               # bad input above, before torch
        from sagmcs.deploy.onnx_export import export_onnx
        path = export_onnx(args.checkpoint, args.out, card, shield)
    else:
        from sagmcs.train.checkpoint import export_policy
        path = export_policy(args.checkpoint, args.out, card, shield)
    console().print(f"policy written to {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def add_parsers(sub) -> None:
    from sagmcs.cli.common import output_file, positive_int

    p = sub.add_parser("compare", help="compare checkpoints and reference policies on the same "
                                       "held-out worlds, with confidence intervals and p-values")
    p.add_argument("--checkpoint", action="append", metavar="PATH",
                   help="checkpoint file, run directory or exported policy, .pt or .onnx "
                        "(repeatable)")
    p.add_argument("--policy", action="append", choices=["random", "greedy"],
                   help="a reference policy (repeatable)")
    p.add_argument("--preset", help="world preset (default: the first checkpoint's config)")
    p.add_argument("--config", help="world config file (default: the first checkpoint's)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field, e.g. --set env.num_uavs=10 (repeatable)")
    p.add_argument("--episodes", type=positive_int, default=128,
                   help="held-out worlds, the same for every policy (default 128)")
    p.add_argument("--seed", type=int, default=2026, help="first evaluation seed (held out: "
                   "training worlds use seeds >= 2**32)")
    p.add_argument("--dropout", help="comm dropout, or comma-separated values: a table per value, "
                                     "each on the same worlds (default: the config's)")
    p.add_argument("--shield", choices=["on", "off", "both"],
                   help="evaluate each checkpoint with its action shield on, off or both ways "
                        "(default: as its config says; model.action_shield)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("export", help="write a checkpoint's policy as a weights-only file")
    p.add_argument("--checkpoint", required=True, help="checkpoint file or run directory")
    p.add_argument("--out", required=True, type=output_file,
                   help="output path (.pt, or .onnx for --format onnx)")
    p.add_argument("--card", help="JSON file with the model card to embed")
    p.add_argument("--shield", choices=["on", "off"],
                   help="record the action shield on or off in the exported config (default: "
                        "the checkpoint's; model.action_shield)")
    p.add_argument("--format", choices=["torch", "onnx"], default="torch",
                   help="torch: weights-only policy file (default); onnx: the acting network "
                        "for onnxruntime, card in its metadata (the deploy extra)")
    p.add_argument("--force", action="store_true",
                   help="replace --out if it exists (default: refuse; a shipped policy file is "
                        "not overwritten by a typo)")
    p.set_defaults(func=cmd_export)
