# syntax=docker/dockerfile:1
#
# The sagmcs image: the simulator, the trainer and the services on CPU torch.
# Build it from the repository root (the build context must hold pyproject.toml):
#
#     docker build -f deploy/Dockerfile -t sagmcs:latest .
#
# The CUDA build, for the learner's GPU nodes (KubeRay group learner-gpu):
#
#     docker build -f deploy/Dockerfile -t sagmcs:cuda \
#         --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu126 --build-arg TORCH_CUDA=1 .
#
# The same image runs every role:
#     docker run --rm sagmcs:latest env rollout --preset tiny --episodes 2
#     docker run --rm -p 127.0.0.1:9100:9100 -p 127.0.0.1:50051:50051 -v "$PWD/runs:/data/runs" \
#         sagmcs:latest serve --run-dir /data/runs/tiny --host 0.0.0.0
# and it is the Ray head/worker image of deploy/kuberay/*.yaml (KubeRay replaces the
# entrypoint with its own `ray start` command).
FROM python:3.11-slim

# TORCH_INDEX: the PyTorch wheel index. The CPU one (default) makes the exact pin torch==2.13.0
# of constraints-cpu.txt resolve to the CPU wheel (2.13.0+cpu), not the multi-GB CUDA build; a
# CUDA index (with TORCH_CUDA=1) gives the same version's CUDA wheel.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG TORCH_CUDA=0
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_EXTRA_INDEX_URL=${TORCH_INDEX} \
    RAY_USAGE_STATS_ENABLED=0

# wget: KubeRay's liveness/readiness probes call it inside the Ray containers.
RUN apt-get update \
    && apt-get install -y --no-install-recommends wget \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/sagmcs
COPY pyproject.toml README.md LICENSE constraints-cpu.txt ./
COPY sagmcs ./sagmcs
COPY services ./services
COPY proto ./proto
# The deploy extra (onnx, onnxscript, onnxruntime): `sagmcs export --format onnx`, ONNX files in
# evaluate/compare/render and `bench onboard` work in the image too.
RUN pip install -c constraints-cpu.txt '.[deploy]' \
    && python -c "import os, torch; assert bool(torch.version.cuda) == (os.environ['TORCH_CUDA'] == '1'), torch.__version__" \
    && python -c "import onnx, onnxruntime, onnxscript" \
    && sagmcs --help > /dev/null

# Non-root user (uid 1000, like the rayproject images); /data holds run directories.
RUN useradd --create-home --uid 1000 --shell /bin/bash sagmcs \
    && mkdir -p /data/runs \
    && chown -R sagmcs:sagmcs /data
USER sagmcs
WORKDIR /home/sagmcs

# 9100: Prometheus metrics; 50051: gRPC query API. Both bind 127.0.0.1 unless told otherwise
# (`sagmcs serve --host 0.0.0.0`, `sagmcs train --set services.bind_host=0.0.0.0`).
# 6379 (GCS), 8265 (dashboard / job API) and 10001 (Ray client) when the container is a Ray head.
EXPOSE 9100 50051 6379 8265 10001

# For `serve` and `train`, which serve the metrics endpoint on 9100; other commands exit before
# the first check matters.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9100/metrics', timeout=4)"]

ENTRYPOINT ["sagmcs"]
CMD ["--help"]
