"""The gRPC query API against a real server on 127.0.0.1: every RPC, a live stream, the argument
checks, the stream bound, the bearer token, TLS, the health service and reflection."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import subprocess
import threading
import time

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from sagmcs.env import metrics as env_metrics
from sagmcs.train.rundir import RunDir, read_jsonl
from services.api.v1 import evaluator_pb2 as pb
from services.api.v1 import evaluator_pb2_grpc as pb_grpc
from services.api.grpc_server import (DIAGNOSTIC_NAMES, METRIC_NAMES, SERVICE_NAME, NotReady,
                                  RunDirSource, serve)

DEADLINE = 20.0   # seconds; every call and stream in these tests is bounded by it
INVALID = grpc.StatusCode.INVALID_ARGUMENT


@contextlib.contextmanager
def running(source, credentials=None, **kw):
    """A server on 127.0.0.1 and a stub connected to it; stops both on exit."""
    kw.setdefault("poll_interval", 0.05)
    server, port = serve(source, **kw)
    target = f"127.0.0.1:{port}"
    channel = (grpc.secure_channel(target, credentials, [("grpc.ssl_target_name_override",
                                                          "localhost")])
               if credentials is not None else grpc.insecure_channel(target))
    try:
        yield pb_grpc.EvaluatorStub(channel), channel, port
    finally:
        channel.close()
        server.stop(None).wait(5)


def code_of(call, *args, **kw) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.RpcError) as info:
        result = call(*args, timeout=DEADLINE, **kw)
        if hasattr(result, "__next__"):   # a stream fails on its first message
            next(result)
    return info.value.code(), info.value.details()


class FakeSource:
    """An EvaluationSource under the test's control."""

    def __init__(self, history=None, ready=True):
        self.records = list(history or [])
        self.ready = ready
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()

    def status(self):
        return {"counters": {"env_steps": 5, "episodes": 1, "updates": 2, "weights_version": 2,
                             "evaluations": len(self.records)},
                "components": [{"name": "learner", "state": "running", "pid": 42, "restarts": 1},
                               {"name": "actor_0", "state": "restarting", "pid": None,
                                "restarts": 3}]}

    def history(self):
        return list(self.records)

    def evaluate(self, episodes, seed, dropout):
        if not self.ready:
            raise NotReady("no weights yet")
        self.entered.set()
        assert self.gate.wait(DEADLINE)
        return {m: {"mean": 1.0, "std": 0.0} for m in METRIC_NAMES} | diagnostics(2) | {
            "weights_version": 2, "updates": 2, "episodes": episodes, "seed": seed or 0,
            "comm_dropout": dropout or 0.0}


def diagnostics(updates: int) -> dict:
    """Distinct diagnostic values of an evaluation at ``updates`` (none of them 0)."""
    return {name: {"mean": updates + 0.125 * (i + 1) * (-1) ** i, "std": 0.0625 * (i + 1)}
            for i, name in enumerate(DIAGNOSTIC_NAMES)}


def record(updates: int, with_diagnostics: bool = True) -> dict:
    return {"step": 10 * updates, "episode": updates, "updates": updates,
            "weights_version": updates, "time": time.time(),
            **{m: {"mean": float(updates), "std": 0.5} for m in METRIC_NAMES},
            **(diagnostics(updates) if with_diagnostics else {})}


def diagnostics_of(message) -> dict:
    return {name: {"mean": getattr(message.diagnostics, name).mean,
                   "std": getattr(message.diagnostics, name).std} for name in DIAGNOSTIC_NAMES}


# ------------------------------------------------------------------------------ every RPC

def test_status_latest_history_of_a_run_dir(trained_run):
    path, result = trained_run
    with running(RunDirSource(path)) as (stub, _, _):
        status = stub.GetStatus(pb.GetStatusRequest(), timeout=DEADLINE)
        c = result.counters
        assert (status.counters.env_steps, status.counters.episodes, status.counters.updates,
                status.counters.weights_version, status.counters.evaluations) == \
            (c.env_steps, c.episodes, c.updates, c.weights_version, c.evaluations)
        assert [(x.name, x.state, x.pid) for x in status.components] == \
            [("api", "running", os.getpid())]
        assert status.config_hash == json.loads((path / "config.json").read_text())["config_hash"]
        assert status.run_dir == str(path) and status.time > 0

        lines = read_jsonl(path / "evaluations.jsonl")
        latest = stub.GetLatestEvaluation(pb.GetLatestEvaluationRequest(), timeout=DEADLINE)
        assert latest.index == len(lines) - 1 and latest.updates == c.updates
        for name in METRIC_NAMES:
            metric = getattr(latest.metrics, name)
            assert (metric.mean, metric.std) == (lines[-1][name]["mean"], lines[-1][name]["std"])
        assert set(DIAGNOSTIC_NAMES) <= lines[-1].keys()     # the trainer records them
        assert diagnostics_of(latest) == {k: lines[-1][k] for k in DIAGNOSTIC_NAMES}
        assert (latest.step, latest.episode, latest.weights_version, latest.time) == \
            (lines[-1]["step"], lines[-1]["episode"], lines[-1]["weights_version"], lines[-1]["time"])

        full = stub.ListEvaluations(pb.ListEvaluationsRequest(), timeout=DEADLINE)
        assert full.total == len(lines) and [e.updates for e in full.evaluations] == \
            [r["updates"] for r in lines]
        assert [e.index for e in full.evaluations] == list(range(len(lines)))
        last = stub.ListEvaluations(pb.ListEvaluationsRequest(limit=1), timeout=DEADLINE)
        assert [e.index for e in last.evaluations] == [len(lines) - 1] and last.total == len(lines)
        since = stub.ListEvaluations(pb.ListEvaluationsRequest(since_updates=lines[-1]["updates"]),
                                     timeout=DEADLINE)
        assert [e.updates for e in since.evaluations] == [lines[-1]["updates"]]


def test_evaluate_reproduces_the_final_evaluation(trained_run):
    path, result = trained_run
    final = read_jsonl(path / "evaluations.jsonl")[-1]
    assert final["updates"] == result.counters.updates   # the checkpoint holds these weights
    with running(RunDirSource(path)) as (stub, _, _):
        r = stub.Evaluate(pb.EvaluateRequest(episodes=2), timeout=DEADLINE)   # the run's seed
        assert (r.episodes, r.weights_version, r.updates) == (2, result.counters.weights_version,
                                                              result.counters.updates)
        for name in METRIC_NAMES:
            assert getattr(r.metrics, name).mean == pytest.approx(final[name]["mean"])
        for name in DIAGNOSTIC_NAMES:
            assert getattr(r.diagnostics, name).mean == pytest.approx(final[name]["mean"])
            assert getattr(r.diagnostics, name).std == pytest.approx(final[name]["std"])
        other = stub.Evaluate(pb.EvaluateRequest(episodes=1, seed=7, comm_dropout=0.0),
                              timeout=DEADLINE)
        assert (other.episodes, other.seed, other.comm_dropout) == (1, 7, 0.0)
        assert other.seconds > 0 and math.isfinite(other.metrics.cfe.mean)


def test_watch_receives_an_evaluation_appended_while_watching(run_copy):
    with running(RunDirSource(run_copy)) as (stub, _, _):
        stream = stub.WatchEvaluations(pb.WatchEvaluationsRequest(include_latest=True),
                                       timeout=DEADLINE)
        first = next(stream)                      # the server has taken its snapshot
        n = len(read_jsonl(run_copy / "evaluations.jsonl"))
        assert first.index == n - 1
        RunDir(run_copy).append_evaluation(record(first.updates + 8))
        new = next(stream)
        assert (new.index, new.updates) == (n, first.updates + 8)
        assert new.metrics.cfe.mean == float(first.updates + 8)
        assert diagnostics_of(new) == diagnostics(first.updates + 8)
        stream.cancel()
        with pytest.raises(grpc.RpcError) as info:
            next(stream)
        assert info.value.code() == grpc.StatusCode.CANCELLED


def test_diagnostics_come_through_every_rpc_and_old_records_give_empty_ones():
    assert DIAGNOSTIC_NAMES == env_metrics.DIAGNOSTIC_NAMES
    assert METRIC_NAMES == env_metrics.METRIC_NAMES          # Metrics keeps exactly its 5 fields
    old, new = record(1, with_diagnostics=False), record(3)
    source = FakeSource([old, new])
    empty = {name: {"mean": 0.0, "std": 0.0} for name in DIAGNOSTIC_NAMES}
    with running(source) as (stub, _, _):
        latest = stub.GetLatestEvaluation(pb.GetLatestEvaluationRequest(), timeout=DEADLINE)
        assert diagnostics_of(latest) == diagnostics(3)
        assert latest.diagnostics.drained_share.mean == 3.125
        assert latest.diagnostics.station_visits.mean == 2.75
        assert latest.diagnostics.collisions.std == 0.1875
        assert latest.metrics.cfe.mean == 3.0                 # the metrics are unchanged
        listed = stub.ListEvaluations(pb.ListEvaluationsRequest(), timeout=DEADLINE).evaluations
        assert [diagnostics_of(e) for e in listed] == [empty, diagnostics(3)]
        assert all(listed[0].diagnostics.HasField(name) for name in DIAGNOSTIC_NAMES)
        stream = stub.WatchEvaluations(pb.WatchEvaluationsRequest(include_latest=True),
                                       timeout=DEADLINE)
        assert diagnostics_of(next(stream)) == diagnostics(3)
        source.records.append(record(5))
        assert diagnostics_of(next(stream)) == diagnostics(5)
        stream.cancel()
        answer = stub.Evaluate(pb.EvaluateRequest(episodes=1), timeout=DEADLINE)
        assert diagnostics_of(answer) == diagnostics(2)
        assert answer.metrics.reward.mean == 1.0


def test_watch_ends_when_the_server_stops():
    source = FakeSource([record(1)])
    server, port = serve(source, poll_interval=0.05)
    with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
        stream = pb_grpc.EvaluatorStub(channel).WatchEvaluations(
            pb.WatchEvaluationsRequest(include_latest=True), timeout=DEADLINE)
        assert next(stream).updates == 1
        assert server.stop(None).wait(DEADLINE)          # the server stopped …
        with pytest.raises(grpc.RpcError) as info:
            next(stream)
        # … and the open stream ended because of it (UNAVAILABLE "Cancelling all calls", or
        # CANCELLED), not with the call's own DEADLINE_EXCEEDED, which is how a stream that the
        # stop left open would end
        assert info.value.code() in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.CANCELLED), \
            info.value.code()


def test_latest_before_any_evaluation_and_evaluate_before_weights():
    with running(FakeSource([], ready=False)) as (stub, _, _):
        code, details = code_of(stub.GetLatestEvaluation, pb.GetLatestEvaluationRequest())
        assert code == grpc.StatusCode.NOT_FOUND and "no evaluation" in details
        assert stub.ListEvaluations(pb.ListEvaluationsRequest(), timeout=DEADLINE).total == 0
        code, details = code_of(stub.Evaluate, pb.EvaluateRequest(episodes=1))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "no weights" in details
        status = stub.GetStatus(pb.GetStatusRequest(), timeout=DEADLINE)
        assert [(c.name, c.state, c.pid, c.restarts) for c in status.components] == \
            [("learner", "running", 42, 1), ("actor_0", "restarting", 0, 3)]


def test_empty_run_dir_has_no_checkpoint_yet(tmp_path):
    with running(RunDirSource(tmp_path / "fresh")) as (stub, _, _):
        status = stub.GetStatus(pb.GetStatusRequest(), timeout=DEADLINE)
        assert status.counters.env_steps == 0 and status.counters.evaluations == 0
        code, details = code_of(stub.Evaluate, pb.EvaluateRequest(episodes=1))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "no checkpoint" in details


# ------------------------------------------------------------------------------ bounds

@pytest.mark.parametrize("request_kw, field", [
    (dict(episodes=0), "episodes"), (dict(episodes=65), "episodes"),
    (dict(episodes=-3), "episodes"), (dict(episodes=2, seed=-1), "seed"),
    (dict(episodes=2, seed=2**32), "seed"),              # a training world's seed: not held out
    (dict(episodes=2, comm_dropout=1.5), "comm_dropout"),
    (dict(episodes=2, comm_dropout=-0.1), "comm_dropout"),
    (dict(episodes=2, comm_dropout=float("nan")), "comm_dropout"),
])
def test_evaluate_rejects_invalid_arguments_naming_the_field(request_kw, field):
    source = FakeSource()
    with running(source) as (stub, _, _):
        code, details = code_of(stub.Evaluate, pb.EvaluateRequest(**request_kw))
        assert code == INVALID and details.startswith(f"{field}:"), details
        assert not source.entered.is_set()


@pytest.mark.parametrize("request_kw, field", [(dict(limit=-1), "limit"),
                                               (dict(since_updates=-5), "since_updates")])
def test_list_rejects_invalid_arguments_naming_the_field(request_kw, field):
    with running(FakeSource([record(1)])) as (stub, _, _):
        code, details = code_of(stub.ListEvaluations, pb.ListEvaluationsRequest(**request_kw))
        assert code == INVALID and details.startswith(f"{field}:"), details


def test_max_episodes_is_configurable():
    with running(FakeSource(), max_episodes=4) as (stub, _, _):
        assert stub.Evaluate(pb.EvaluateRequest(episodes=4), timeout=DEADLINE).episodes == 4
        code, details = code_of(stub.Evaluate, pb.EvaluateRequest(episodes=5))
        assert code == INVALID and "between 1 and 4" in details


def test_concurrent_streams_are_bounded_and_released():
    with running(FakeSource([record(1)]), max_streams=2) as (stub, _, _):
        def open_stream():
            s = stub.WatchEvaluations(pb.WatchEvaluationsRequest(include_latest=True),
                                      timeout=DEADLINE)
            assert next(s).updates == 1     # admitted
            return s
        streams = [open_stream(), open_stream()]
        code, details = code_of(stub.WatchEvaluations, pb.WatchEvaluationsRequest())
        assert code == grpc.StatusCode.RESOURCE_EXHAUSTED and "at most 2" in details
        # unary calls still work while the streams are open
        assert stub.GetStatus(pb.GetStatusRequest(), timeout=DEADLINE).counters.updates == 2
        for s in streams:
            s.cancel()
        deadline = time.monotonic() + 10
        while True:   # the slots come back once the server has seen the cancellations
            try:
                s = open_stream()
                break
            except grpc.RpcError as exc:
                assert exc.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
                assert time.monotonic() < deadline, "stream slots were not released"
                time.sleep(0.05)
        s.cancel()


def test_concurrent_evaluations_are_bounded():
    source = FakeSource()
    source.gate.clear()
    with running(source, max_evaluations=1) as (stub, _, _):
        first = stub.Evaluate.future(pb.EvaluateRequest(episodes=1), timeout=DEADLINE)
        assert source.entered.wait(DEADLINE)
        code, details = code_of(stub.Evaluate, pb.EvaluateRequest(episodes=1))
        assert code == grpc.StatusCode.RESOURCE_EXHAUSTED and "at a time" in details
        source.gate.set()
        assert first.result(timeout=DEADLINE).episodes == 1
        assert stub.Evaluate(pb.EvaluateRequest(episodes=1), timeout=DEADLINE).episodes == 1


# ------------------------------------------------------------------------------ access

def test_bearer_token():
    token = "s3cret-token"
    with running(FakeSource([record(1)]), token=token) as (stub, channel, _):
        request = pb.GetStatusRequest()
        for metadata in ((), (("authorization", "Bearer wrong"),), (("authorization", token),)):
            code, details = code_of(stub.GetStatus, request, metadata=metadata)
            assert code == grpc.StatusCode.UNAUTHENTICATED and "bearer token" in details
        code, _ = code_of(stub.WatchEvaluations, pb.WatchEvaluationsRequest(include_latest=True))
        assert code == grpc.StatusCode.UNAUTHENTICATED
        good = (("authorization", f"Bearer {token}"),)
        assert stub.GetStatus(request, timeout=DEADLINE, metadata=good).counters.updates == 2
        stream = stub.WatchEvaluations(pb.WatchEvaluationsRequest(include_latest=True),
                                       timeout=DEADLINE, metadata=good)
        assert next(stream).updates == 1
        stream.cancel()
        # liveness probes need no token
        health = health_pb2_grpc.HealthStub(channel)
        assert health.Check(health_pb2.HealthCheckRequest(), timeout=DEADLINE).status == \
            health_pb2.HealthCheckResponse.SERVING


def test_health_service():
    with running(FakeSource()) as (_, channel, _):
        health = health_pb2_grpc.HealthStub(channel)
        for name in ("", SERVICE_NAME):
            answer = health.Check(health_pb2.HealthCheckRequest(service=name), timeout=DEADLINE)
            assert answer.status == health_pb2.HealthCheckResponse.SERVING
        with pytest.raises(grpc.RpcError) as info:
            health.Check(health_pb2.HealthCheckRequest(service="nope.Service"), timeout=DEADLINE)
        assert info.value.code() == grpc.StatusCode.NOT_FOUND


def test_server_reflection_lists_and_describes_the_services():
    with running(FakeSource()) as (_, channel, _):
        stub = reflection_pb2_grpc.ServerReflectionStub(channel)
        requests = [reflection_pb2.ServerReflectionRequest(list_services=""),
                    reflection_pb2.ServerReflectionRequest(file_containing_symbol=SERVICE_NAME)]
        listed, described = list(stub.ServerReflectionInfo(iter(requests), timeout=DEADLINE))
        names = {s.name for s in listed.list_services_response.service}
        assert {SERVICE_NAME, "grpc.health.v1.Health",
                "grpc.reflection.v1alpha.ServerReflection"} <= names
        from google.protobuf import descriptor_pb2
        files = [descriptor_pb2.FileDescriptorProto.FromString(raw)
                 for raw in described.file_descriptor_response.file_descriptor_proto]
        ours = next(f for f in files if f.name == "sagmcs/v1/evaluator.proto")
        assert ours.package == "sagmcs.v1"
        assert {m.name for m in ours.service[0].method} == {
            "GetStatus", "GetLatestEvaluation", "ListEvaluations", "WatchEvaluations", "Evaluate"}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")
def test_tls(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key), "-out", str(cert),
                    "-days", "1", "-subj", "/CN=localhost",
                    "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
                   check=True, capture_output=True, timeout=30)
    creds = grpc.ssl_channel_credentials(cert.read_bytes())
    with running(FakeSource([record(3)]), credentials=creds, tls=(cert, key)) as (stub, _, port):
        assert stub.GetLatestEvaluation(pb.GetLatestEvaluationRequest(),
                                        timeout=DEADLINE).updates == 3
        with grpc.insecure_channel(f"127.0.0.1:{port}") as plain:   # plaintext is refused
            with pytest.raises(grpc.RpcError) as info:
                pb_grpc.EvaluatorStub(plain).GetStatus(pb.GetStatusRequest(), timeout=5)
            assert info.value.code() == grpc.StatusCode.UNAVAILABLE


LOOPBACK_HEX = {"0100007F", "0000000000000000FFFF00000100007F",   # 127.0.0.1, ::ffff:127.0.0.1
                "00000000000000000000000001000000"}                     # ::1


def test_binds_loopback_by_default_and_refuses_a_taken_port():
    with running(FakeSource()) as (_, _, port):
        tables = [t for t in ("/proc/net/tcp", "/proc/net/tcp6") if os.path.exists(t)]
        listening = [line.split()[1] for t in tables for line in open(t).read().splitlines()[1:]
                     if line.split()[3] == "0A"]   # state LISTEN
        ours = [addr.split(":")[0] for addr in listening if int(addr.split(":")[1], 16) == port]
        if tables:
            assert ours and set(ours) <= LOOPBACK_HEX, ours
        with pytest.raises(OSError, match="cannot bind"):
            serve(FakeSource(), port=port)


def test_a_live_run_evaluates_its_latest_weights_before_any_checkpoint(run_copy):
    """A distributed run's API evaluates the weights the learner published last (the driver
    hands the source a reader of the weights store), so Evaluate works before the first
    checkpoint and reports that version."""
    from sagmcs.train import checkpoint as ckpt
    weights = ckpt.load_checkpoint(run_copy / "checkpoints" / "latest.pt")[1]["learner"]
    (run_copy / "checkpoints" / "latest.pt").unlink()              # no checkpoint yet
    final = read_jsonl(run_copy / "evaluations.jsonl")[-1]
    live = lambda: (final["weights_version"], float(weights["alpha"]), weights["model"])  # noqa: E731
    with running(RunDirSource(run_copy, weights=live)) as (stub, _, _):
        r = stub.Evaluate(pb.EvaluateRequest(episodes=2), timeout=DEADLINE)
        assert r.weights_version == r.updates == final["weights_version"]
        assert r.metrics.cfe.mean == pytest.approx(final["cfe"]["mean"])
    with running(RunDirSource(run_copy, weights=lambda: None)) as (stub, _, _):
        code, details = code_of(stub.Evaluate, pb.EvaluateRequest(episodes=1))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "no checkpoint" in details
