env: predator_prey
method:
  name: idmo
  label: IDMO+MO
  meta: true
seed: 2
dataset:
  path: null
  cache_dir: /work/studies/cache
  size: 10000
  seed: 0
  num_envs: 1
  env_kwargs:
    num_landmark_neighbors: null
    num_agent_neighbors: null
    radius: null
    knn_mode: masked
  operator:
    edge_fraction: 0.9
    half_extent: 1.0
    num_obstacles: 2
  keyboard: {}
split:
  fractions:
  - 0.7
  - 0.21
  - 0.09
  by: episode
  seed: 2
model:
  _target_: torchrl_bv.modules.MultiGroupWorldModel
  _convert_: all
  groups:
    adversary:
      _target_: torchrl_bv.modules.GaussianWorldModel
      observation_dim: 16
      action_dim: 5
      group: adversary
      n_agents: 3
      discrete_actions: true
      hidden_sizes:
      - 100
      - 100
      - 100
      activation_class:
        _target_: hydra.utils.get_class
        path: torch.nn.ReLU
    agent:
      _target_: torchrl_bv.modules.GaussianWorldModel
      observation_dim: 14
      action_dim: 5
      group: agent
      n_agents: 1
      discrete_actions: true
      hidden_sizes:
      - 100
      - 100
      - 100
      activation_class:
        _target_: hydra.utils.get_class
        path: torch.nn.ReLU
loss:
  _target_: torchrl_bv.objectives.IDMOLoss
  alpha: 0.5
optimizer:
  _target_: torchrl_bv.optim.TAdam
  lr: 0.0001
meta:
  policy:
    _target_: torchrl_bv.meta.BetaMetaPolicy
    init_mean: 0.5
    init_concentration: 4.0
    hidden_size: 100
    parametrization: mean_concentration
    input_scale: 100.0
  optimizer:
    _target_: torchrl_bv.optim.TAdam
    lr: 0.01
  entropy_coef: 0.0
  warmup_epochs: 0
  num_samples: 1
  meta_every: 5
  per_agent: false
meta_objective:
  _target_: torchrl_bv.meta.OpenLoopError
  horizon: 10
  num_sequences: 256
val_objectives: {}
train:
  epochs: 20
  batch_size: 64
  checkpoint_every: 1
  drop_last: false
  progress: false
  compile: false
eval:
  horizons:
  - 1
  - 10
  num_sequences: 256
resume: true
threads: 1
device: cpu
logger: csv
population: {}
