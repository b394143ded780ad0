"""The distributed actor–learner service on Ray (DESIGN §4): rollout actors, sharded replay,
learner, evaluator, Prometheus exporter and gRPC API. Thin wrappers over ``sagmcs`` objects.

This package is the home of the service layer; the ``sagmcs`` package never imports it."""
