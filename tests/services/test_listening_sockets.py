"""Every port a local distributed run listens on is loopback-only or refuses a caller without
Ray's token: a real `sagmcs train` on its own local cluster, its process tree's listening TCP
sockets read from /proc, and each non-loopback one called without credentials."""

from __future__ import annotations

import ipaddress
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import grpc
import pytest

pytestmark = pytest.mark.slow

QUICK = ["env.episode_length=10", "replay.min_size=20", "learning.batch_size=8",
         "eval.episodes=2", "eval.interval_updates=40", "replay.samples_per_insert=1.6"]
#: One real method of each kind of Ray gRPC server (GCS, raylet node manager and object manager,
#: core workers, dashboard agent): a server that checks tokens refuses them with UNAUTHENTICATED.
RAY_METHODS = ("/ray.rpc.NodeInfoGcsService/GetAllNodeInfo", "/ray.rpc.NodeManagerService/GetNodeStats",
               "/ray.rpc.ObjectManagerService/Pull", "/ray.rpc.CoreWorkerService/GetCoreWorkerStats",
               "/ray.rpc.ReporterService/GetTraceback")


def _listening_inodes() -> dict[str, tuple[str, int]]:
    out = {}
    for path, family in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6", socket.AF_INET6)):
        for line in open(path).read().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A":                                   # TCP_LISTEN
                continue
            hexip, hexport = fields[1].split(":")
            raw = bytes.fromhex(hexip)
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            out[fields[9]] = (socket.inet_ntop(family, raw), int(hexport, 16))
    return out


def _descendants(root: int) -> set[int]:
    parents = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            parents[int(pid)] = int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            pass
    tree, grew = {root}, True
    while grew:
        new = {p for p, pp in parents.items() if pp in tree} - tree
        tree |= new
        grew = bool(new)
    return tree


def listening_sockets(root: int) -> list[tuple[str, int, str]]:
    """(address, port, process name) of the TCP sockets the process tree of ``root`` listens on."""
    inodes, found = _listening_inodes(), set()
    for pid in _descendants(root):
        try:
            name = open(f"/proc/{pid}/comm").read().strip()
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:[") and link[8:-1] in inodes:
                found.add((*inodes[link[8:-1]], name))
    return sorted(found)


def refuses_without_token(ip: str, port: int) -> str | None:
    """How the port refused an unauthenticated caller (HTTP 401/403 or gRPC UNAUTHENTICATED),
    or None when it did not."""
    host = "127.0.0.1" if ip in ("0.0.0.0", "::") else (f"[{ip}]" if ":" in ip else ip)
    try:
        with urllib.request.urlopen(f"http://{host}:{port}/", timeout=3):
            return None                                  # an HTTP server that answered
    except urllib.error.HTTPError as exc:
        return f"HTTP {exc.code}" if exc.code in (401, 403) else None
    except Exception:
        pass                                             # not HTTP/1: try gRPC
    with grpc.insecure_channel(f"{host}:{port}") as channel:
        for method in RAY_METHODS:
            call = channel.unary_unary(method, request_serializer=lambda x: x,
                                       response_deserializer=lambda x: x)
            try:
                call(b"", timeout=5)
                return None                              # answered without a token
            except grpc.RpcError as exc:
                if exc.code() == grpc.StatusCode.UNAUTHENTICATED:
                    return f"gRPC UNAUTHENTICATED ({method.rsplit('/', 1)[1]})"
    return None


def test_every_port_of_a_local_run_is_loopback_or_authenticated(tmp_path):
    sets = [x for s in QUICK for x in ("--set", s)]
    proc = subprocess.Popen([sys.executable, "-m", "sagmcs", "train", "--preset", "tiny", *sets,
                             "--episodes", "100000", "--run-dir", str(tmp_path / "run"),
                             "--metrics-port", "0", "--grpc-port", "0", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        training = tmp_path / "run" / "training.jsonl"
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if training.is_file() and training.read_text().count("\n") >= 2:
                break
            time.sleep(0.5)
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        sockets = listening_sockets(proc.pid)
        verdicts = {}
        for ip, port, name in sockets:
            addr = ipaddress.ip_address(ip)
            mapped = getattr(addr, "ipv4_mapped", None)         # ::ffff:127.0.0.1
            loopback = addr.is_loopback or bool(mapped and mapped.is_loopback)
            verdicts[(ip, port, name)] = "loopback" if loopback else refuses_without_token(ip, port)
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.communicate(timeout=180)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    open_ports = [k for k, v in verdicts.items() if v is None]
    assert not open_ports, f"listening without loopback or a token check: {open_ports}"
    names = {name for _, _, name in sockets}
    assert {"gcs_server", "raylet"} <= names, sockets            # the cluster was looked at
    assert any(v == "loopback" and n == "python" for (_, _, n), v in verdicts.items()), \
        "the run's own endpoints (metrics, gRPC) on loopback"
    assert any(v and v.startswith("gRPC UNAUTHENTICATED") for v in verdicts.values())
