# @package _global_
# MPE predator-prey (mpe2 simple_tag_v4; simple_tag_v3 on mpe2 1.1, the same world): 3 predators
# (16-D), 1 prey (14-D), 2 obstacles, discrete moves; scripted controllers. One model per agent,
# all with the same hyperparameters.
env: predator_prey        # environment id understood by torchrl_bv.data

dataset:
  path: null              # an existing dataset directory; null = <cache_dir>/<env>-n<size>-s<seed>-<operator hash>, collected when absent
  cache_dir: ${oc.env:TORCHRL_BV_CACHE,'~/.cache/torchrl_bv'}  # where collected datasets are cached
  size: 30000             # environment steps collected when the dataset is absent
  seed: 0                 # seed of the collection (environment resets)
  num_envs: 1             # MPE worlds stepped together while collecting: 1 = the reference dataset; e.g. 8 collects ~2x faster, a different (seeded) dataset
  env_kwargs:             # observation options of simple_tag (null = the reference's full observation)
    num_landmark_neighbors: null  # partial observability: each agent sees only its k nearest obstacles
    num_agent_neighbors: null     # each agent sees only its k nearest other agents (the scripted controllers need all 3)
    radius: null          # entities farther than this are hidden (refused with the scripted controllers, which need every agent)
    knn_mode: masked      # masked: hidden entities are zeroed, sizes stay 16/14; compact: nearest first, sizes shrink
  operator:               # the scripted controllers (torchrl_bv.data.PredatorPreyConfig)
    edge_fraction: 0.9    # beyond this fraction of the half-width/height an agent is steered back
    half_extent: 1.0      # half-width (= half-height) of the arena, in world units
    num_obstacles: 2      # obstacles in the observation (to locate the other agents)
  keyboard: {}            # (LunarLander only)
