# Ray (`pip install "torchrl_bv[ray]"`): joins the Ray cluster at ray.init.address,
#   torchrl-bv sweep ... hydra/launcher=ray hydra.launcher.ray.init.address=HEAD_IP:6379
# (or starts a local instance when the address is null; ray_local does that on loopback).
# The Hydra Ray launcher's own config, with object_store_memory set: the launcher would
# otherwise set it to 75 MB, and Ray refuses any object_store_memory when it joins an
# existing cluster (the cluster's nodes set their own with `ray start`).
_target_: hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher
ray:
  init:
    address: null         # HOST:PORT of the head node (or "auto"); null = start a local instance
    object_store_memory: null  # null = Ray's default (a cluster's: set by `ray start`)
  remote: {}              # ray.remote options of every run, e.g. num_cpus: 1
