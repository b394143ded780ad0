"""The studies of the paper's §5: which variants each trains, how each is evaluated, and the
paper's own numbers to print beside ours."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Variant:
    name: str
    """Directory name of the variant's trials."""
    label: str
    """How tables and figures name it (the paper's label)."""
    overrides: tuple[str, ...] = ()
    """``--set`` overrides on top of the preset."""
    x: float | None = None
    """The variant's position on a figure's x axis (Figure 7: the scale factor)."""


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    variants: tuple[Variant, ...]
    references: tuple[str, ...] = ("greedy", "random")
    """Reference policies evaluated beside the trained ones."""
    eval_dropouts: tuple[float | None, ...] = (None,)
    """Comm dropouts every trained policy is evaluated at (None: the trial's own)."""
    figure: str = "bars"
    """bars (a table as bar charts), dropout (metric against eval dropout), scale."""
    notes: str = ""


_MS = Variant("ms-sdrgn", "ms-SDRGN")
_SCALES = (0.5, 1.0, 1.5, 2.0)

STUDIES: dict[str, Study] = {s.name: s for s in (
    Study("table1", "Table 1: ms-SDRGN against the DRL baselines (same raw inputs)", (
        _MS,
        Variant("dgn", "DGN", ("model.kind=dgn",)),
        Variant("maac", "MAAC", ("model.kind=maac",)),
        Variant("dqn", "DQN", ("model.kind=dqn",)),
    )),
    Study("table3", "Table 3: ablations of ms-SDRGN", (
        _MS,
        Variant("minus-ms", "ms-SDRGN-ms", ("model.multiscale=false",)),
        Variant("minus-soft", "ms-SDRGN-Soft", ("model.soft=false",)),
        Variant("minus-1gat", "ms-SDRGN-1GAT", ("model.gat_layers=1",)),
        Variant("minus-2gat", "ms-SDRGN-2GAT", ("model.gat_layers=0",)),
        Variant("minus-gru", "ms-SDRGN-GRU", ("model.recurrent=false",)),
    )),
    Study("fig6", "Figure 6: trained with comm dropout 0.5 and 0, evaluated at 0 … 1", (
        Variant("dropout-0.5", "trained at p = 0.5", ("env.comm_dropout=0.5",)),
        Variant("dropout-0", "trained at p = 0", ("env.comm_dropout=0.0",)),
    ), references=("greedy",), eval_dropouts=tuple(round(0.1 * i, 1) for i in range(11)),
        figure="dropout"),
    Study("fig7", "Figure 7: CNN against linear local encoder at scale factors 0.5 … 2.0",
          tuple(Variant(f"{enc}-s{s:g}", f"{label} s={s:g}",
                        (f"env.scale={s}",) + (() if enc == "cnn" else ("model.multiscale=false",)),
                        x=s)
                for enc, label in (("cnn", "CNN"), ("linear", "linear")) for s in _SCALES),
          references=(), figure="scale",
          notes="Table 2's radii scale with s; larger s means larger local windows and maps, "
                "so trials at s ≥ 1.5 cost several times a trial at 0.5."),
)}

#: The paper's Table 1 and Table 3 (mean ± std over its 1,000 evaluation episodes).
PAPER: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "table1": {
        "ms-SDRGN": {"reward": (6025.82, 911.13), "cfe": (0.8911, 0.1699),
                     "coverage": (1.5345, 0.1509), "fairness": (0.5205, 0.0423),
                     "energy": (0.9067, 0.0347)},
        "DGN": {"reward": (4730.38, 840.32), "cfe": (0.8104, 0.1802),
                "coverage": (1.4636, 0.1600), "fairness": (0.5032, 0.0514),
                "energy": (0.9226, 0.0514)},
        "MAAC": {"reward": (4670.71, 783.61), "cfe": (0.8587, 0.1799),
                 "coverage": (1.4496, 0.1519), "fairness": (0.5255, 0.0484),
                 "energy": (0.8992, 0.0373)},
        "DQN": {"reward": (3291.03, 631.22), "cfe": (0.6273, 0.1367),
                "coverage": (1.3332, 0.1554), "fairness": (0.5027, 0.0521),
                "energy": (1.0819, 0.0227)},
    },
    "table3": {
        "ms-SDRGN": {"reward": (6025.82, 911.13), "cfe": (0.8911, 0.1699)},
        "ms-SDRGN-ms": {"reward": (5198.48, 877.04), "cfe": (0.8674, 0.1985)},
        "ms-SDRGN-Soft": {"reward": (5337.79, 814.41), "cfe": (0.8592, 0.1791)},
        "ms-SDRGN-1GAT": {"reward": (5523.05, 905.01), "cfe": (0.8102, 0.1762)},
        "ms-SDRGN-2GAT": {"reward": (4984.57, 837.96), "cfe": (0.7956, 0.1729)},
        "ms-SDRGN-GRU": {"reward": (4318.14, 815.62), "cfe": (0.8017, 0.1878)},
    },
}

__all__ = ["Study", "Variant", "STUDIES", "PAPER"]
