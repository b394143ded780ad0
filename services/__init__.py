"""The distributed actor–learner service on Ray (DESIGN §4): rollout actors, sharded replay,
learner, evaluator, Prometheus exporter and gRPC API. Thin wrappers over ``sagmcs`` objects.

This package is the home of the service layer; the ``sagmcs`` package never imports it.

- ``services.api``: Python modules generated from ``proto/sagmcs/v1/*.proto`` (``proto/generate.sh``).
- ``services.grpc_server``: the ``sagmcs.v1.Evaluator`` servicer over an ``EvaluationSource``
  (``RunDirSource`` reads a run directory), with health and reflection; ``serve()``.
- ``services.metrics``: ``MetricsExporter``, the Prometheus metrics on their own registry.
- ``services.query``: the ``sagmcs query`` client (``python -m services.query``).
"""
