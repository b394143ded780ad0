from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Metric(_message.Message):
    __slots__ = ("mean", "std")
    MEAN_FIELD_NUMBER: _ClassVar[int]
    STD_FIELD_NUMBER: _ClassVar[int]
    mean: float
    std: float
    def __init__(self, mean: _Optional[float] = ..., std: _Optional[float] = ...) -> None: ...

class Metrics(_message.Message):
    __slots__ = ("reward", "cfe", "coverage", "fairness", "energy")
    REWARD_FIELD_NUMBER: _ClassVar[int]
    CFE_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_FIELD_NUMBER: _ClassVar[int]
    FAIRNESS_FIELD_NUMBER: _ClassVar[int]
    ENERGY_FIELD_NUMBER: _ClassVar[int]
    reward: Metric
    cfe: Metric
    coverage: Metric
    fairness: Metric
    energy: Metric
    def __init__(self, reward: _Optional[_Union[Metric, _Mapping]] = ..., cfe: _Optional[_Union[Metric, _Mapping]] = ..., coverage: _Optional[_Union[Metric, _Mapping]] = ..., fairness: _Optional[_Union[Metric, _Mapping]] = ..., energy: _Optional[_Union[Metric, _Mapping]] = ...) -> None: ...

class Diagnostics(_message.Message):
    __slots__ = ("drained_share", "station_visits", "collisions", "r_self", "r_swarm", "r_charge", "r_energy", "shaping")
    DRAINED_SHARE_FIELD_NUMBER: _ClassVar[int]
    STATION_VISITS_FIELD_NUMBER: _ClassVar[int]
    COLLISIONS_FIELD_NUMBER: _ClassVar[int]
    R_SELF_FIELD_NUMBER: _ClassVar[int]
    R_SWARM_FIELD_NUMBER: _ClassVar[int]
    R_CHARGE_FIELD_NUMBER: _ClassVar[int]
    R_ENERGY_FIELD_NUMBER: _ClassVar[int]
    SHAPING_FIELD_NUMBER: _ClassVar[int]
    drained_share: Metric
    station_visits: Metric
    collisions: Metric
    r_self: Metric
    r_swarm: Metric
    r_charge: Metric
    r_energy: Metric
    shaping: Metric
    def __init__(self, drained_share: _Optional[_Union[Metric, _Mapping]] = ..., station_visits: _Optional[_Union[Metric, _Mapping]] = ..., collisions: _Optional[_Union[Metric, _Mapping]] = ..., r_self: _Optional[_Union[Metric, _Mapping]] = ..., r_swarm: _Optional[_Union[Metric, _Mapping]] = ..., r_charge: _Optional[_Union[Metric, _Mapping]] = ..., r_energy: _Optional[_Union[Metric, _Mapping]] = ..., shaping: _Optional[_Union[Metric, _Mapping]] = ...) -> None: ...

class Evaluation(_message.Message):
    __slots__ = ("index", "step", "episode", "updates", "weights_version", "time", "metrics", "diagnostics")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    WEIGHTS_VERSION_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    DIAGNOSTICS_FIELD_NUMBER: _ClassVar[int]
    index: int
    step: int
    episode: int
    updates: int
    weights_version: int
    time: float
    metrics: Metrics
    diagnostics: Diagnostics
    def __init__(self, index: _Optional[int] = ..., step: _Optional[int] = ..., episode: _Optional[int] = ..., updates: _Optional[int] = ..., weights_version: _Optional[int] = ..., time: _Optional[float] = ..., metrics: _Optional[_Union[Metrics, _Mapping]] = ..., diagnostics: _Optional[_Union[Diagnostics, _Mapping]] = ...) -> None: ...

class Counters(_message.Message):
    __slots__ = ("env_steps", "episodes", "updates", "weights_version", "evaluations")
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    WEIGHTS_VERSION_FIELD_NUMBER: _ClassVar[int]
    EVALUATIONS_FIELD_NUMBER: _ClassVar[int]
    env_steps: int
    episodes: int
    updates: int
    weights_version: int
    evaluations: int
    def __init__(self, env_steps: _Optional[int] = ..., episodes: _Optional[int] = ..., updates: _Optional[int] = ..., weights_version: _Optional[int] = ..., evaluations: _Optional[int] = ...) -> None: ...

class Component(_message.Message):
    __slots__ = ("name", "state", "pid", "restarts")
    NAME_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    RESTARTS_FIELD_NUMBER: _ClassVar[int]
    name: str
    state: str
    pid: int
    restarts: int
    def __init__(self, name: _Optional[str] = ..., state: _Optional[str] = ..., pid: _Optional[int] = ..., restarts: _Optional[int] = ...) -> None: ...

class GetStatusRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GetStatusResponse(_message.Message):
    __slots__ = ("counters", "components", "run_dir", "config_hash", "time")
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    COMPONENTS_FIELD_NUMBER: _ClassVar[int]
    RUN_DIR_FIELD_NUMBER: _ClassVar[int]
    CONFIG_HASH_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    counters: Counters
    components: _containers.RepeatedCompositeFieldContainer[Component]
    run_dir: str
    config_hash: str
    time: float
    def __init__(self, counters: _Optional[_Union[Counters, _Mapping]] = ..., components: _Optional[_Iterable[_Union[Component, _Mapping]]] = ..., run_dir: _Optional[str] = ..., config_hash: _Optional[str] = ..., time: _Optional[float] = ...) -> None: ...

class GetLatestEvaluationRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListEvaluationsRequest(_message.Message):
    __slots__ = ("since_updates", "limit")
    SINCE_UPDATES_FIELD_NUMBER: _ClassVar[int]
    LIMIT_FIELD_NUMBER: _ClassVar[int]
    since_updates: int
    limit: int
    def __init__(self, since_updates: _Optional[int] = ..., limit: _Optional[int] = ...) -> None: ...

class ListEvaluationsResponse(_message.Message):
    __slots__ = ("evaluations", "total")
    EVALUATIONS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    evaluations: _containers.RepeatedCompositeFieldContainer[Evaluation]
    total: int
    def __init__(self, evaluations: _Optional[_Iterable[_Union[Evaluation, _Mapping]]] = ..., total: _Optional[int] = ...) -> None: ...

class WatchEvaluationsRequest(_message.Message):
    __slots__ = ("include_latest",)
    INCLUDE_LATEST_FIELD_NUMBER: _ClassVar[int]
    include_latest: bool
    def __init__(self, include_latest: _Optional[bool] = ...) -> None: ...

class EvaluateRequest(_message.Message):
    __slots__ = ("episodes", "seed", "comm_dropout")
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    COMM_DROPOUT_FIELD_NUMBER: _ClassVar[int]
    episodes: int
    seed: int
    comm_dropout: float
    def __init__(self, episodes: _Optional[int] = ..., seed: _Optional[int] = ..., comm_dropout: _Optional[float] = ...) -> None: ...

class EvaluateResponse(_message.Message):
    __slots__ = ("metrics", "weights_version", "updates", "episodes", "seed", "comm_dropout", "seconds", "diagnostics")
    METRICS_FIELD_NUMBER: _ClassVar[int]
    WEIGHTS_VERSION_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    COMM_DROPOUT_FIELD_NUMBER: _ClassVar[int]
    SECONDS_FIELD_NUMBER: _ClassVar[int]
    DIAGNOSTICS_FIELD_NUMBER: _ClassVar[int]
    metrics: Metrics
    weights_version: int
    updates: int
    episodes: int
    seed: int
    comm_dropout: float
    seconds: float
    diagnostics: Diagnostics
    def __init__(self, metrics: _Optional[_Union[Metrics, _Mapping]] = ..., weights_version: _Optional[int] = ..., updates: _Optional[int] = ..., episodes: _Optional[int] = ..., seed: _Optional[int] = ..., comm_dropout: _Optional[float] = ..., seconds: _Optional[float] = ..., diagnostics: _Optional[_Union[Diagnostics, _Mapping]] = ...) -> None: ...
