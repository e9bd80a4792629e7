# SLURM through submitit: one job per run (`torchrl-bv sweep hydra/launcher=slurm ...`).
# Adapt partition/account/time to your cluster; every submitit_slurm key can be overridden.
defaults:
  - submitit_slurm
timeout_min: 120          # wall-clock limit per run (LunarLander SPMO+MO: ~3 s/epoch on one core, ~10-15 min for 200)
cpus_per_task: 1          # CPU cores per run (runs use threads=1)
gpus_per_node: 0          # the models are small: CPUs are enough
mem_gb: 4                 # memory per run (the 70k-transition dataset is ~7 MB)
nodes: 1                  # one node per run
tasks_per_node: 1         # one process per run
partition: null           # your partition, e.g. hydra.launcher.partition=cpu
array_parallelism: 256    # runs allowed to be scheduled at once
setup: []                 # shell lines run before each job, e.g. ["source ~/venv/bin/activate"]
