"""The service commands' flags are checked before anything starts (services/commands/flags.py,
services/api/ports.py):
a text file or a key of another certificate as the API's TLS files, and a taken port, are one
line and exit status 2, not a gRPC bind failure (after Ray started, for train) with C-core
logs before it."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys

import pytest

from services.commands.flags import check_tls_ca, check_tls_pair

needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None,
                                   reason="openssl is not installed")


def _pair(folder, name):
    cert, key = folder / f"{name}.pem", folder / f"{name}.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(key), "-out", str(cert),
                    "-days", "1", "-subj", "/CN=localhost"], check=True, capture_output=True,
                   timeout=30)
    return str(cert), str(key)


@needs_openssl
def test_a_certificate_and_its_key_pass_and_anything_else_is_one_line(tmp_path):
    cert, key = _pair(tmp_path, "a")
    other_cert, other_key = _pair(tmp_path, "b")
    text = tmp_path / "text.pem"
    text.write_text("not a certificate\n")
    check_tls_pair(cert, key)
    check_tls_ca(cert)
    for bad_cert, bad_key in ((str(text), key), (cert, str(text)), (cert, other_key)):
        with pytest.raises(ValueError) as info:
            check_tls_pair(bad_cert, bad_key)
        message = str(info.value)
        assert message.startswith("--tls-cert/--tls-key: ") and "\n" not in message, message
        assert bad_cert in message and bad_key in message
    with pytest.raises(ValueError, match="--tls-ca: .* holds no PEM CA certificate"):
        check_tls_ca(str(text))
    assert other_cert


def test_serve_refuses_text_files_as_tls_files_in_one_line(tmp_path):
    text = tmp_path / "text.pem"
    text.write_text("not a certificate\n")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "serve", "--run-dir",
                           str(tmp_path), "--grpc-port", "0", "--metrics-port", "0",
                           "--tls-cert", str(text), "--tls-key", str(text)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--tls-cert/--tls-key" in lines[0], proc.stderr


def test_serve_refuses_a_taken_port_in_one_line(trained_run):
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "services.cli", "serve", "--run-dir",
                               str(trained_run[0]), "--grpc-port", str(port), "--metrics-port",
                               "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == (f"sagmcs serve: error: gRPC: cannot bind 127.0.0.1:{port} "
                           "(Address already in use)\n"), proc.stderr


def test_serve_refuses_a_run_whose_config_is_broken(tmp_path):
    (tmp_path / "config.json").write_text("{not json")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "serve", "--run-dir",
                           str(tmp_path), "--grpc-port", "0", "--metrics-port", "0"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "config.json is not a run's config (" in lines[0], proc.stderr
