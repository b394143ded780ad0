"""The distributed actor–learner service on Ray (DESIGN §4): thin wrappers that run ``sagmcs``'s
parts in processes, move data between them and serve what they measure. ``sagmcs`` never imports
this package. By role, each layer importing only those above it in this list:

- ``services.actors``: the Ray actors (rollout, weights store, replay shard, learner, evaluator)
  and their fault points.
- ``services.api``: what a run serves: the ``sagmcs.v1.Evaluator`` gRPC API (generated code,
  message conversion, servicer, evaluation sources) and the Prometheus exporter.
- ``services.run``: launching and driving a run (start Ray, build and supervise the service, the
  driver loop, core placement) and an experiment's grid on Ray.
- ``services.bench``: whole-service benchmarks (``sagmcs bench system``, ``bench soak``).
- ``services.commands``: the service's commands (``train``, ``serve``, ``query``, ``experiment
  run``) and their flags; ``services.cli`` is the one console entry, ``sagmcs``.
"""
