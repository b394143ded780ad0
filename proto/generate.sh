#!/usr/bin/env bash
# Regenerates the Python modules of the gRPC API from proto/sagmcs/v1/*.proto into services/api/v1/
# (or into the directory given as the first argument). Needs grpcio-tools:
#     proto/generate.sh            # rewrite services/api/v1/evaluator_pb2{,_grpc}.py and .pyi
#     PYTHON=python3 proto/generate.sh /tmp/out
# The modules are generated flat and the generated `from sagmcs.v1 import …` is rewritten to
# `from services.api.v1 import …`, so the generated code never shadows the `sagmcs` package.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-$root/services/api/v1}"
python="${PYTHON:-python}"
if [[ -z "${PYTHON:-}" && -x "$root/.venv/bin/python" ]]; then python="$root/.venv/bin/python"; fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$out"
cd "$root/proto"
"$python" -m grpc_tools.protoc -I . --python_out="$tmp" --grpc_python_out="$tmp" --pyi_out="$tmp" \
    sagmcs/v1/*.proto
for f in "$tmp"/sagmcs/v1/*; do
    sed -e 's/^from sagmcs\.v1 import /from services.api.v1 import /' "$f" > "$out/$(basename "$f")"
done
