# Ray cluster launcher config for sagmcs on AWS, with a GPU node for the learner
# (https://docs.ray.io/en/latest/cluster/vms/references/ray-cluster-configuration.html).
#
#   ray up deploy/ray-cluster-aws.yaml        # run from the repository root (file_mounts use ".")
#   ray exec deploy/ray-cluster-aws.yaml \
#     'cd ~/sagmcs && ~/sagmcs-venv/bin/sagmcs train --address auto --preset small \
#        --run-dir ~/runs/small --metrics-port 9100 --grpc-port 50051'
#   ray down deploy/ray-cluster-aws.yaml
#
# Three node types: the head (the driver, the replay shards, the evaluator), CPU workers for
# the rollout actors, and one GPU worker for the learner. learning.device=auto (the default)
# makes the Ray learner ask for one GPU when the cluster has one, so Ray places it on the
# learner_gpu node; rollout actors and the evaluator act on CPU. That node installs the CUDA
# wheel of the same torch version, every other node the CPU wheel.
# `ray up` returns once the head runs; the workers join after it (`ray exec … 'ray status'`
# lists the GPU once learner_gpu has). A run started before that puts an `auto` learner on CPU;
# `--set learning.device=cuda` refuses to start without a GPU instead. Endpoints, token and
# port forwarding: as in ray-cluster.yaml.

cluster_name: sagmcs

auth_mode: token

provider:
  type: aws
  region: us-west-2                     # PLACEHOLDER
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu                      # the user of the AMIs below

max_workers: 9
upscaling_speed: 1.0
idle_timeout_minutes: 5

# Every node but learner_gpu: a virtualenv with the project, where the exact pin torch==2.13.0
# of constraints-cpu.txt resolves to the CPU wheel from the CPU index. (A node type's own
# worker_setup_commands replace these, so learner_gpu repeats the steps it shares: &anchors.)
setup_commands:
  - &venv test -x ~/sagmcs-venv/bin/python || python3 -m venv ~/sagmcs-venv
  - >-
    cd ~/sagmcs && ~/sagmcs-venv/bin/python -m pip install --quiet
    --extra-index-url https://download.pytorch.org/whl/cpu -c constraints-cpu.txt .
  - &path grep -q sagmcs-venv ~/.bashrc || echo 'export PATH=$HOME/sagmcs-venv/bin:$PATH' >> ~/.bashrc
head_setup_commands: []
worker_setup_commands: []

available_node_types:
  head:
    node_config:
      InstanceType: c7i.2xlarge         # 8 vCPUs
      ImageId: ami-PLACEHOLDER          # PLACEHOLDER: an Ubuntu 22.04+ image with python3-venv
    resources: {}
  rollout:
    min_workers: 2
    max_workers: 8
    node_config:
      InstanceType: c7i.2xlarge
      ImageId: ami-PLACEHOLDER          # PLACEHOLDER: the head's image
    resources: {}
  learner_gpu:
    # one node per learner: a learner group (`sagmcs train --num-learners N`) asks N GPUs and the
    # autoscaler adds learner_gpu nodes up to max_workers
    min_workers: 1
    max_workers: 4
    node_config:
      InstanceType: g6.2xlarge          # one NVIDIA L4, 8 vCPUs
      ImageId: ami-PLACEHOLDER          # PLACEHOLDER: an image with the NVIDIA driver (a Deep Learning AMI)
    # The autoscaler schedules by these; the learner actor's num_gpus=1 lands here.
    resources: {CPU: 8, GPU: 1}
    # The CUDA wheel of the same torch version, and a check that it sees the GPU.
    worker_setup_commands:
      - *venv
      - >-
        cd ~/sagmcs && ~/sagmcs-venv/bin/python -m pip install --quiet
        --extra-index-url https://download.pytorch.org/whl/cu126 -c constraints-cpu.txt .
      - ~/sagmcs-venv/bin/python -c "import torch; assert torch.cuda.is_available(), 'no CUDA'"
      - *path
head_node_type: head

file_mounts:
  ~/sagmcs: .
rsync_exclude:
  - .venv
  - .git
  - runs
  - out
  - "**/__pycache__"
  - "*.egg-info"

head_start_ray_commands:
  - ~/sagmcs-venv/bin/ray stop
  - >-
    ulimit -n 65536; RAY_USAGE_STATS_ENABLED=0 ~/sagmcs-venv/bin/ray start --head --port=6379
    --object-store-memory=2000000000 --dashboard-host=127.0.0.1
    --autoscaling-config=~/ray_bootstrap_config.yaml
# `ray start` detects the learner_gpu node's GPU itself.
worker_start_ray_commands:
  - ~/sagmcs-venv/bin/ray stop
  - >-
    ulimit -n 65536; RAY_USAGE_STATS_ENABLED=0 ~/sagmcs-venv/bin/ray start
    --address=$RAY_HEAD_IP:6379 --object-store-memory=2000000000
