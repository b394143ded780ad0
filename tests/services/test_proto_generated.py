"""The committed modules in services/api/v1/ are what proto/generate.sh makes of proto/."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
API = ROOT / "services" / "api" / "v1"


def committed_tools_version() -> str:
    text = (API / "evaluator_pb2_grpc.py").read_text()
    return re.search(r"GRPC_GENERATED_VERSION = '([^']+)'", text).group(1)


def test_generated_modules_are_up_to_date(tmp_path):
    grpc_tools = pytest.importorskip("grpc_tools", reason="grpcio-tools is not installed")
    from grpc_tools import grpc_version

    if grpc_version.VERSION != committed_tools_version():
        pytest.skip(f"grpcio-tools {grpc_version.VERSION} is installed but the modules were "
                    f"generated with {committed_tools_version()}; output differs by version")
    assert grpc_tools
    proc = subprocess.run(["bash", str(ROOT / "proto" / "generate.sh"), str(tmp_path)],
                          env={**os.environ, "PYTHON": sys.executable}, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    fresh = sorted(p.name for p in tmp_path.iterdir())
    assert fresh == ["evaluator_pb2.py", "evaluator_pb2.pyi", "evaluator_pb2_grpc.py"]
    committed = sorted(p.name for p in API.iterdir() if p.is_file() and p.name != "__init__.py")
    assert committed == fresh, "services/api/v1/ holds files generate.sh does not make"
    stale = [name for name in fresh if (tmp_path / name).read_bytes() != (API / name).read_bytes()]
    assert not stale, f"run proto/generate.sh: {stale} differ from proto/sagmcs/v1/evaluator.proto"


def test_generated_code_never_imports_a_sagmcs_module():
    for path in API.glob("*.py"):
        assert not re.search(r"^\s*(from|import) sagmcs", path.read_text(), re.M), path.name
