# Ray on this machine: starts a local Ray instance bound to the loopback interface.
# On a cluster use `hydra/launcher=ray hydra.launcher.ray.init.address=HEAD_IP:6379` instead.
defaults:
  - ray                   # recipes/hydra/launcher/ray.yaml
ray:
  init:
    address: null         # null = start a local instance (or "auto" / "HOST:PORT" to join one)
    _node_ip_address: 127.0.0.1  # bind to loopback only
    include_dashboard: false     # no dashboard web server
    num_cpus: null        # CPUs offered to the runs; null = all
    object_store_memory: 78643200  # 75 MB, what the Hydra Ray launcher sets for a local instance
  remote:
    num_cpus: 1           # CPUs reserved per run
