env: lunar_lander
method:
  name: spmo
  label: SPMO
  meta: false
seed: 1
dataset:
  path: null
  cache_dir: /work/studies/cache
  size: 20000
  seed: 0
  num_envs: 16
  env_kwargs: {}
  operator:
    reaction_delay: 3
    noise_std: 0.15
    noise_correlation: 0.95
    tremor_std: 0.05
    input_gain: 1.5
    overcorrection_prob: 0.01
    overcorrection_steps: 10
    overcorrection_gain: 2.0
  keyboard:
    fps: 50.0
    window_scale: 1.0
split:
  fractions:
  - 0.7
  - 0.21
  - 0.09
  by: episode
  seed: 1
model:
  _target_: torchrl_bv.modules.GaussianWorldModel
  observation_dim: 8
  action_dim: 2
  hidden_sizes:
  - 100
  - 100
  - 100
  activation_class:
    _target_: hydra.utils.get_class
    path: torch.nn.ReLU
loss:
  _target_: torchrl_bv.objectives.SPMOLoss
  alpha: 0.0
  beta: 0.0001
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
    lr: 0.0001
  entropy_coef: 0.0
  warmup_epochs: 0
  num_samples: 1
  meta_every: null
  per_agent: false
meta_objective:
  _target_: torchrl_bv.meta.OpenLoopNLL
  horizon: 10
  num_sequences: 256
  shift: utopia
val_objectives:
  w0:
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.0
  w05:
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.5
  w1:
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 1.0
  w0_raw:
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.0
    shift: none
  w05_raw:
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.5
    shift: none
  w1_raw:
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 1.0
    shift: none
  h1:
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 1
    num_sequences: 256
  h10:
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 10
    num_sequences: 256
  h1_raw:
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 1
    num_sequences: 256
    shift: none
  h10_raw:
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 10
    num_sequences: 256
    shift: none
  err1:
    _target_: torchrl_bv.meta.OpenLoopError
    horizon: 1
    num_sequences: 256
  err10:
    _target_: torchrl_bv.meta.OpenLoopError
    horizon: 10
    num_sequences: 256
train:
  epochs: 60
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
