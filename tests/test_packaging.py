"""Package boundaries: ``sagmcs`` never imports Ray, gRPC or Prometheus (DESIGN §4.2)."""

import ast
import subprocess
import sys
from pathlib import Path

import sagmcs

FORBIDDEN = {"ray", "grpc", "grpc_tools", "prometheus_client", "services"}


def test_no_service_imports_in_sagmcs_sources():
    root = Path(sagmcs.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert not offenders


def test_importing_everything_loads_no_service_module():
    code = ("import sys, sagmcs, sagmcs.cli, sagmcs.policies, sagmcs.rollout, sagmcs.bench, "
            "sagmcs.env.render, sagmcs.env.pettingzoo_env; "
            f"bad = [m for m in sys.modules if m.split('.')[0] in {sorted(FORBIDDEN)!r}]; "
            "print(bad); assert not bad")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
