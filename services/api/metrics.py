"""The Prometheus exporter (DESIGN §4.4): one ``CollectorRegistry`` of the training service's
metrics, updated from evaluation records and training stats, served over HTTP.

    exporter = MetricsExporter()
    port = exporter.start_http()                 # 127.0.0.1, a free port; GET /metrics
    exporter.update_from_evaluation(record)      # a line of evaluations.jsonl
    exporter.update_from_training({"env_steps": 4096, "updates": 120, "loss": 0.3, "alpha": 0.05,
                                   "replay_size": {"0": 800, "1": 790}, "policy_lag": [0, 1, 3]})

Counters take the service's running totals (``env_steps``, ``episodes``, ``updates``,
``actor_restarts``, the learner's seconds updating and waiting) and advance by the difference, so feeding the same totals twice counts
nothing twice and a total that goes backwards (a fresh run) is ignored.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Iterable, Mapping

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

#: Upper bounds of the policy-lag histogram, in weights versions.
POLICY_LAG_BUCKETS = (0, 1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)

#: metric name → (evaluation record key) of the latest-evaluation gauges.
EVAL_GAUGES = {
    "sagmcs_eval_cfe": ("cfe", "CFE (coverage x fairness / energy) at the end of an episode, mean "
                               "over the episodes of the latest evaluation"),
    "sagmcs_eval_coverage": ("coverage", "Coverage index at the end of an episode, mean over the "
                                         "episodes of the latest evaluation"),
    "sagmcs_eval_fairness": ("fairness", "Fairness index at the end of an episode, mean over the "
                                         "episodes of the latest evaluation"),
    "sagmcs_eval_energy": ("energy", "Mean energy consumption per UAV and step, mean over the "
                                     "episodes of the latest evaluation"),
    "sagmcs_eval_episode_reward": ("reward", "Episodic reward summed over UAVs and steps, mean "
                                             "over the episodes of the latest evaluation"),
}

#: metric name → (evaluation record key, help) of the behaviour-diagnostic gauges (set only from a
#: record that has the key: older records have no diagnostics).
EVAL_DIAGNOSTIC_GAUGES = {
    "sagmcs_eval_drained_share": ("drained_share", "Share of UAV-steps begun with an empty "
                                                   "battery, mean over the episodes of the latest "
                                                   "evaluation"),
    "sagmcs_eval_station_visits": ("station_visits", "Arrivals at a charging station per UAV and "
                                                     "episode, mean over the episodes of the "
                                                     "latest evaluation"),
    "sagmcs_eval_collisions": ("collisions", "Collisions per UAV and episode, mean over the "
                                             "episodes of the latest evaluation"),
}
#: The ``term`` label values of ``sagmcs_eval_reward_term`` (evaluation record keys).
REWARD_TERMS = ("r_self", "r_swarm", "r_charge", "r_energy", "shaping")

#: training-stats key → metric name (as exposed, with _total), for the counters.
TRAINING_COUNTERS = {"env_steps": "sagmcs_env_steps_total", "episodes": "sagmcs_episodes_total",
                     "updates": "sagmcs_learner_updates_total",
                     "actor_restarts": "sagmcs_actor_restarts_total",
                     "learner_update_s": "sagmcs_learner_update_seconds_total",
                     "learner_wait_s": "sagmcs_learner_wait_seconds_total",
                     "learner_group_wait_s": "sagmcs_learner_group_wait_seconds_total"}


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _eval_mean(record: Mapping[str, Any], key: str) -> float | None:
    value = record.get(key)
    if value is None and isinstance(record.get("metrics"), Mapping):
        value = record["metrics"].get(key)
    return _number(value.get("mean")) if isinstance(value, Mapping) else _number(value)


class MetricsExporter:
    """The service's metrics on their own registry (never the process-global one). Every family
    is exposed from the first scrape: the evaluation and learner gauges read NaN until there is
    an evaluation or an update (not a misleading 0), and ``sagmcs_replay_size`` has a series
    per shard (``shards`` of them; NaN until the shard first reports)."""

    def __init__(self, registry: CollectorRegistry | None = None, shards: int = 0):
        self.registry = registry if registry is not None else CollectorRegistry()
        r = self.registry
        self._lock = threading.Lock()
        self.eval_gauges = {name: Gauge(name, help_text, registry=r)
                            for name, (_, help_text) in EVAL_GAUGES.items()}
        self.eval_diagnostic_gauges = {name: Gauge(name, help_text, registry=r)
                                       for name, (_, help_text) in EVAL_DIAGNOSTIC_GAUGES.items()}
        self.eval_reward_term = Gauge("sagmcs_eval_reward_term", "Mean per UAV and step of a "
                                      "reward term, mean over the episodes of the latest "
                                      "evaluation", ["term"], registry=r)
        for term in REWARD_TERMS:   # every term is exposed from the start, like the other gauges
            self.eval_reward_term.labels(term=term)
        self.learner_loss = Gauge("sagmcs_learner_loss", "Loss of the latest learner update "
                                  "(soft-Q TD loss, or the critic loss for MAAC)", registry=r)
        self.learner_alpha = Gauge("sagmcs_learner_alpha", "Entropy temperature alpha of the "
                                   "learner", registry=r)
        self.policy_entropy = Gauge("sagmcs_policy_entropy", "Mean entropy of the policy over the "
                                    "latest training batch, in nats", registry=r)
        self.weights_version = Gauge("sagmcs_weights_version", "Version of the latest published "
                                     "policy weights", registry=r)
        self.replay_size = Gauge("sagmcs_replay_size", "Transitions (env time steps) held by a "
                                 "replay shard", ["shard"], registry=r)
        self.env_steps = Counter("sagmcs_env_steps", "Environment steps taken by the rollout "
                                 "actors (one per env and time step)", registry=r)
        self.episodes = Counter("sagmcs_episodes", "Training episodes completed by the rollout "
                                "actors", registry=r)
        self.updates = Counter("sagmcs_learner_updates", "Gradient updates made by the learner",
                               registry=r)
        self.actor_restarts = Counter("sagmcs_actor_restarts", "Restarts of rollout actors, "
                                      "replay shards and the evaluator after a failure", registry=r)
        self.policy_lag = Histogram("sagmcs_policy_lag", "Weights versions between the policy that "
                                    "acted and the learner that trained on the data",
                                    buckets=POLICY_LAG_BUCKETS, registry=r)
        self.learner_update_seconds = Counter(
            "sagmcs_learner_update_seconds", "Seconds the learner spent in gradient updates "
            "(its rate is the learner's busy share: near 1 means learning is the bottleneck)",
            registry=r)
        self.learner_wait_seconds = Counter(
            "sagmcs_learner_wait_seconds", "Seconds the learner waited for replay batches "
            "(rate limiter, empty or restarting shards)", registry=r)
        self.learner_group_wait_seconds = Counter(
            "sagmcs_learner_group_wait_seconds", "Of the update seconds, those the learner (rank 0 "
            "of a learner group) waited in the gradients' all-reduce, for it and for slower ranks",
            registry=r)
        self._counters = {"env_steps": self.env_steps, "episodes": self.episodes,
                          "updates": self.updates, "actor_restarts": self.actor_restarts,
                          "learner_update_s": self.learner_update_seconds,
                          "learner_wait_s": self.learner_wait_seconds,
                          "learner_group_wait_s": self.learner_group_wait_seconds}
        self._totals = {k: 0.0 for k in self._counters}
        self._gauges = {"loss": self.learner_loss, "alpha": self.learner_alpha,
                        "entropy": self.policy_entropy, "weights_version": self.weights_version}
        unknown = [*self.eval_gauges.values(), *self.eval_diagnostic_gauges.values(),
                   *(self.eval_reward_term.labels(term=t) for t in REWARD_TERMS),
                   self.learner_loss, self.learner_alpha, self.policy_entropy,
                   *(self.replay_size.labels(shard=str(i)) for i in range(shards))]
        for gauge in unknown:
            gauge.set(math.nan)
        self._http = None

    # ------------------------------------------------------------------ updates
    def update_from_evaluation(self, record: Mapping[str, Any]) -> None:
        """Sets the ``sagmcs_eval_*`` gauges from an evaluation record ({"mean", "std"} per
        metric and diagnostic, as in ``evaluations.jsonl``; a bare number is taken as the mean).
        A key the record lacks (a diagnostic of an older record) leaves its gauge as it was."""
        gauges = [(self.eval_gauges[name], key) for name, (key, _) in EVAL_GAUGES.items()]
        gauges += [(self.eval_diagnostic_gauges[name], key)
                   for name, (key, _) in EVAL_DIAGNOSTIC_GAUGES.items()]
        gauges += [(self.eval_reward_term.labels(term=term), term) for term in REWARD_TERMS]
        for gauge, key in gauges:
            mean = _eval_mean(record, key)
            if mean is not None:
                gauge.set(mean)

    def update_from_training(self, stats: Mapping[str, Any]) -> None:
        """Updates from a training-stats mapping; every key is optional:

        - ``loss``, ``alpha``, ``entropy``, ``weights_version``: gauges;
        - ``env_steps``, ``episodes`` (or ``episode``), ``updates``, ``actor_restarts``,
          ``learner_update_s``, ``learner_wait_s``, ``learner_group_wait_s``: running totals for
          the counters;
        - ``replay_size``: an int (one shard, "0") or a mapping shard → size;
        - ``policy_lag``: an iterable of lags (versions) to observe.
        """
        with self._lock:
            for key, gauge in self._gauges.items():
                value = _number(stats.get(key))
                if value is not None:
                    gauge.set(value)
            totals = dict(stats)
            if "episodes" not in totals and "episode" in totals:
                totals["episodes"] = totals["episode"]
            for key, counter in self._counters.items():
                value = _number(totals.get(key))
                if value is not None and value > self._totals[key]:
                    counter.inc(value - self._totals[key])
                    self._totals[key] = value
            sizes = stats.get("replay_size")
            if sizes is not None:
                self.set_replay_sizes(sizes if isinstance(sizes, Mapping) else {"0": sizes})
            lags = stats.get("policy_lag")
            if lags is not None:
                self.observe_policy_lag(lags if isinstance(lags, Iterable) else [lags])

    def set_replay_sizes(self, sizes: Mapping[Any, Any]) -> None:
        for shard, size in sizes.items():
            value = _number(size)
            if value is not None:
                self.replay_size.labels(shard=str(shard)).set(value)

    def observe_policy_lag(self, lags: Iterable[Any]) -> None:
        for lag in lags:
            value = _number(lag)
            if value is not None and value >= 0:
                self.policy_lag.observe(value)

    # ------------------------------------------------------------------ exposition
    def render(self) -> bytes:
        """The text exposition format, as served on /metrics."""
        return generate_latest(self.registry)

    def start_http(self, host: str = "127.0.0.1", port: int = 0) -> int:
        """Serves /metrics on ``host:port`` in a daemon thread (``port=0`` picks a free port);
        returns the port. Bind another interface than loopback only on an explicit flag."""
        from prometheus_client import start_http_server

        if self._http is not None:
            raise RuntimeError("the metrics endpoint is already running")
        server, thread = start_http_server(port, addr=host, registry=self.registry)
        self._http = (server, thread)
        return int(server.server_port)

    def stop_http(self) -> None:
        if self._http is not None:
            server, thread = self._http
            server.shutdown()
            server.server_close()
            thread.join(timeout=5)
            self._http = None


#: Every metric family the exporter exposes, name → type (as the text format names them).
METRIC_FAMILIES = {
    **{name: "gauge" for name in EVAL_GAUGES},
    **{name: "gauge" for name in EVAL_DIAGNOSTIC_GAUGES}, "sagmcs_eval_reward_term": "gauge",
    "sagmcs_learner_loss": "gauge", "sagmcs_learner_alpha": "gauge",
    "sagmcs_policy_entropy": "gauge", "sagmcs_weights_version": "gauge",
    "sagmcs_replay_size": "gauge",
    **{name: "counter" for name in TRAINING_COUNTERS.values()},
    "sagmcs_policy_lag": "histogram",
}

__all__ = ["MetricsExporter", "METRIC_FAMILIES", "POLICY_LAG_BUCKETS", "REWARD_TERMS"]
