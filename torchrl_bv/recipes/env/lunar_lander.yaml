# @package _global_
# gymnasium LunarLander-v3 (continuous): state 8-D, action 2-D, flown by a human-like pilot.
env: lunar_lander         # environment id understood by torchrl_bv.data

dataset:
  path: null              # an existing dataset directory; null = <cache_dir>/<env>-n<size>-s<seed>-<operator hash>, collected when absent
  cache_dir: ${oc.env:TORCHRL_BV_CACHE,'~/.cache/torchrl_bv'}  # where collected datasets are cached
  size: 70394             # transitions collected when the dataset is absent (whole episodes kept)
  seed: 0                 # seed of the collection (environment resets and operator noise)
  num_envs: 16            # environments stepped together while collecting (part of what determines the data)
  env_kwargs: {}          # (predator-prey only: LunarLander-v3 is always continuous)
  operator:               # the human-like pilot (torchrl_bv.data.LunarLanderPilotConfig)
    reaction_delay: 3     # steps (at 50 frames/s) between seeing a state and reacting to it
    noise_std: 0.15       # std of the slowly drifting input error
    noise_correlation: 0.95  # per-step autocorrelation of that drift, in [0, 1)
    tremor_std: 0.05      # std of the white noise added to the inputs each step
    input_gain: 1.5       # amplification of the command before clipping to [-1, 1] (saturation)
    overcorrection_prob: 0.01  # per-step probability of starting an over-correction
    overcorrection_steps: 10   # length of an over-correction, in steps
    overcorrection_gain: 2.0   # factor on the corrective command during an over-correction
  keyboard:               # the window of `torchrl-bv collect lunar_lander operator=keyboard`
    fps: 50.0             # environment steps per second (50 = real time)
    window_scale: 1.0     # window size relative to the 600 x 400 frame
