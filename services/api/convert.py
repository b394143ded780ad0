"""The API's messages and the project's records, both ways: the field names once, read from the
generated descriptors (so a field added to the .proto is served and printed without another
edit), records (``evaluations.jsonl`` rows, the status) into messages for the server, messages
into the same dicts for the client."""

from __future__ import annotations

import time
from typing import Any

from services.api.v1 import evaluator_pb2 as pb

#: Metric names of an evaluation, in Table 1's order (the fields of ``sagmcs.v1.Metrics``).
METRIC_NAMES = tuple(f.name for f in pb.Metrics.DESCRIPTOR.fields)
#: Behaviour diagnostics of an evaluation (the fields of ``sagmcs.v1.Diagnostics``, the names of
#: ``sagmcs.env.metrics.DIAGNOSTIC_NAMES``).
DIAGNOSTIC_NAMES = tuple(f.name for f in pb.Diagnostics.DESCRIPTOR.fields)
#: Counter fields of the status.
COUNTER_NAMES = tuple(f.name for f in pb.Counters.DESCRIPTOR.fields)


# ------------------------------------------------------------------------------ records → messages

def _metric(record: dict[str, Any], name: str) -> pb.Metric:
    value = record.get(name)
    if value is None and isinstance(record.get("metrics"), dict):
        value = record["metrics"].get(name)
    if isinstance(value, dict):
        return pb.Metric(mean=float(value.get("mean", 0.0)), std=float(value.get("std", 0.0)))
    if isinstance(value, (int, float)):
        return pb.Metric(mean=float(value), std=0.0)
    return pb.Metric()


def metrics_to_proto(record: dict[str, Any]) -> pb.Metrics:
    return pb.Metrics(**{name: _metric(record, name) for name in METRIC_NAMES})


def diagnostics_to_proto(record: dict[str, Any]) -> pb.Diagnostics:
    """The diagnostics of an evaluation record; a key the record lacks (an older record) gives an
    empty Metric."""
    return pb.Diagnostics(**{name: _metric(record, name) for name in DIAGNOSTIC_NAMES})


def evaluation_to_proto(record: dict[str, Any], index: int) -> pb.Evaluation:
    return pb.Evaluation(index=index, step=int(record.get("step", 0)),
                         episode=int(record.get("episode", 0)), updates=int(record.get("updates", 0)),
                         weights_version=int(record.get("weights_version", 0)),
                         time=float(record.get("time", 0.0)), metrics=metrics_to_proto(record),
                         diagnostics=diagnostics_to_proto(record))


def status_to_proto(status: dict[str, Any]) -> pb.GetStatusResponse:
    counters = status.get("counters", {})
    components = [pb.Component(name=str(c.get("name", "")), state=str(c.get("state", "")),
                               pid=int(c.get("pid") or 0), restarts=int(c.get("restarts") or 0))
                  for c in status.get("components", [])]
    return pb.GetStatusResponse(
        counters=pb.Counters(**{k: int(counters.get(k, 0) or 0) for k in COUNTER_NAMES}),
        components=components, run_dir=str(status.get("run_dir", "") or ""),
        config_hash=str(status.get("config_hash", "") or ""), time=time.time())


# ------------------------------------------------------------------------------ messages → records

def _metrics_dict(metrics: pb.Metrics | pb.Diagnostics,
                  names: tuple[str, ...] = METRIC_NAMES) -> dict[str, dict[str, float]]:
    return {k: {"mean": getattr(metrics, k).mean, "std": getattr(metrics, k).std} for k in names}


def _diagnostics_dict(diagnostics: pb.Diagnostics) -> dict[str, dict[str, float]]:
    return _metrics_dict(diagnostics, DIAGNOSTIC_NAMES)


def evaluation_dict(e: pb.Evaluation) -> dict[str, Any]:
    """An evaluation in the shape of an ``evaluations.jsonl`` line (plus its index)."""
    return {"index": e.index, "step": e.step, "episode": e.episode, "updates": e.updates,
            "weights_version": e.weights_version, "time": e.time, **_metrics_dict(e.metrics),
            **_diagnostics_dict(e.diagnostics)}


def status_dict(s: pb.GetStatusResponse) -> dict[str, Any]:
    return {"counters": {k: getattr(s.counters, k) for k in COUNTER_NAMES},
            "components": [{"name": c.name, "state": c.state, "pid": c.pid, "restarts": c.restarts}
                           for c in s.components],
            "run_dir": s.run_dir, "config_hash": s.config_hash, "time": s.time}


def evaluate_dict(r: pb.EvaluateResponse) -> dict[str, Any]:
    return {"weights_version": r.weights_version, "updates": r.updates, "episodes": r.episodes,
            "seed": r.seed, "comm_dropout": r.comm_dropout, "seconds": r.seconds,
            **_metrics_dict(r.metrics), **_diagnostics_dict(r.diagnostics)}


__all__ = ["METRIC_NAMES", "DIAGNOSTIC_NAMES", "COUNTER_NAMES", "metrics_to_proto",
           "diagnostics_to_proto", "evaluation_to_proto", "status_to_proto", "evaluation_dict",
           "status_dict", "evaluate_dict"]
