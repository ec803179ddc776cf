# `ray up deploy/ray-cluster.yaml`: a Ray cluster on machines you already have
# (the "local" provider: plain SSH hosts, no cloud API). Replace the host names, the
# SSH user and key. Every node gets a virtualenv with placeit installed from this
# checkout; the head also runs the worker daemon's database and data folder settings
# from ~/placeit.env.
#
#   ray up deploy/ray-cluster.yaml
#   ray job submit --address http://127.0.0.1:8265 -- placeit batch ~/placeit/deploy/config/exp.yaml
#       (after `ray dashboard deploy/ray-cluster.yaml`, which forwards port 8265)
#   ray down deploy/ray-cluster.yaml
#
# The data folder (PLACEIT_DATA_DIR) must be on storage every node sees (NFS, …) when
# jobs run with `--executor ray-task`; with the default Ray runtime the driver writes
# the datasets, so only the node running the batch or the daemon needs it.

cluster_name: placeit

provider:
  type: local
  head_ip: placeit-head.example.com
  worker_ips:
    - placeit-worker-1.example.com
    - placeit-worker-2.example.com

auth:
  ssh_user: placeit
  ssh_private_key: ~/.ssh/id_ed25519

min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 5

# This checkout is copied to every node.
file_mounts:
  ~/placeit: .

rsync_exclude:
  - "**/.venv"
  - "**/__pycache__"
  - "**/placeit-data"

initialization_commands: []

setup_commands:
  - test -x ~/placeit-venv/bin/python || python3.11 -m venv ~/placeit-venv
  - ~/placeit-venv/bin/pip install --upgrade pip
  - ~/placeit-venv/bin/pip install "$HOME/placeit[all]" "ray[default]>=2.9"
  - >-
    test -f ~/placeit.env || printf '%s\n'
    'export PLACEIT_DATA_DIR=$HOME/placeit-data'
    'export PLACEIT_DATABASE_URL=postgresql+psycopg://placeit@placeit-head.example.com/placeit'
    > ~/placeit.env
  - grep -q placeit.env ~/.bashrc || echo 'source ~/placeit.env; export PATH=$HOME/placeit-venv/bin:$PATH' >> ~/.bashrc

head_setup_commands: []
worker_setup_commands: []

head_start_ray_commands:
  - ~/placeit-venv/bin/ray stop
  - >-
    ulimit -n 65536;
    ~/placeit-venv/bin/ray start --head --port=6379 --num-cpus=1
    --autoscaling-config=~/ray_bootstrap_config.yaml --dashboard-host=127.0.0.1

worker_start_ray_commands:
  - ~/placeit-venv/bin/ray stop
  - ulimit -n 65536; ~/placeit-venv/bin/ray start --address=$RAY_HEAD_IP:6379
