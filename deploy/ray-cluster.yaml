# Ray cluster launcher config for sagmcs (https://docs.ray.io/en/latest/cluster/vms/).
#
#   ray up deploy/ray-cluster.yaml            # run from the repository root (file_mounts use ".")
#   ray attach deploy/ray-cluster.yaml        # a shell on the head
#   ray exec deploy/ray-cluster.yaml \
#     'cd ~/sagmcs && ~/sagmcs-venv/bin/sagmcs train --address auto --preset small \
#        --run-dir ~/runs/small --metrics-port 9100 --grpc-port 50051'
#   ray down deploy/ray-cluster.yaml
#
# `sagmcs train --address auto` joins the cluster the head start command below started
# (`ray start --head`), instead of starting a local one; actors, replay shards, the learner
# and the evaluator are scheduled across the head and the workers. Its metrics (9100) and gRPC
# (50051) endpoints bind 127.0.0.1 on the head: reach them with
#   ray attach deploy/ray-cluster.yaml -p 9100 -p 50051     # port-forwards them to this machine
# or add `--set services.bind_host=0.0.0.0 --token T` to expose them on the head's network
# interface (a gRPC API off loopback is refused without a bearer token).

cluster_name: sagmcs

# Ray token authentication: `ray up` ships this machine's ~/.ray/auth_token (creating one when
# none exists) to the head, which ships it to the workers.
auth_mode: token

# ---------------------------------------------------------------------------------------------
# PLACEHOLDER: an on-premise cluster of machines reachable over SSH. Replace the addresses
# (192.0.2.0/24 is the documentation range: nothing answers there) with your own.
provider:
  type: local
  head_ip: 192.0.2.10          # PLACEHOLDER
  worker_ips:                  # PLACEHOLDER
    - 192.0.2.11
    - 192.0.2.12
# For AWS (CPU rollout workers and a GPU node for the learner), see deploy/ray-cluster-aws.yaml.
# ---------------------------------------------------------------------------------------------

auth:
  ssh_user: ubuntu                         # PLACEHOLDER: a user that exists on every machine
  ssh_private_key: ~/.ssh/id_ed25519       # PLACEHOLDER: its key on this machine

upscaling_speed: 1.0
idle_timeout_minutes: 5

# This checkout goes to ~/sagmcs on every node (relative to where `ray up` runs).
file_mounts:
  ~/sagmcs: .
rsync_exclude:
  - .venv
  - .git
  - runs
  - out
  - "**/__pycache__"
  - "*.egg-info"

# Every node: a virtualenv with the project. constraints-cpu.txt pins torch exactly
# (torch==2.13.0); the PyTorch CPU index makes that pin resolve to the CPU wheel, and on a machine
# with an NVIDIA driver (nvidia-smi) the CUDA index to the same version's CUDA wheel. That machine
# is the learner's GPU node: an on-premise cluster has no node types, but `ray start` detects the
# GPU, and with learning.device=auto (the default) the Ray learner asks for one GPU when the
# cluster has one. (deploy/ray-cluster-aws.yaml declares such a node type on AWS.)
setup_commands:
  - test -x ~/sagmcs-venv/bin/python || python3 -m venv ~/sagmcs-venv
  - >-
    if command -v nvidia-smi > /dev/null; then TORCH_INDEX=https://download.pytorch.org/whl/cu126;
    else TORCH_INDEX=https://download.pytorch.org/whl/cpu; fi;
    cd ~/sagmcs && ~/sagmcs-venv/bin/python -m pip install --quiet
    --extra-index-url $TORCH_INDEX -c constraints-cpu.txt .
  - grep -q sagmcs-venv ~/.bashrc || echo 'export PATH=$HOME/sagmcs-venv/bin:$PATH' >> ~/.bashrc
head_setup_commands: []
worker_setup_commands: []

# --object-store-memory caps Ray's shared-memory store (it defaults to ~30% of RAM); 2 GB is
# ample for the replay shards' compact episodes. The dashboard stays on loopback.
head_start_ray_commands:
  - ~/sagmcs-venv/bin/ray stop
  - >-
    ulimit -n 65536; RAY_USAGE_STATS_ENABLED=0 ~/sagmcs-venv/bin/ray start --head --port=6379
    --object-store-memory=2000000000 --dashboard-host=127.0.0.1
    --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ~/sagmcs-venv/bin/ray stop
  - >-
    ulimit -n 65536; RAY_USAGE_STATS_ENABLED=0 ~/sagmcs-venv/bin/ray start
    --address=$RAY_HEAD_IP:6379 --object-store-memory=2000000000
