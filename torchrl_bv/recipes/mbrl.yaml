# torchrl-bv mbrl: online model-based RL (docs/usage.md, "Online model-based RL").
# Every iteration flies mbrl.episodes real episodes with MPC on the current world model, appends
# them to the run's own dataset (RUN/dataset), splits it again by episode and trains the same model
# (the same trainer: optimiser state, twins, meta-policy and t-Adam state carry over) for mbrl.epochs
# more epochs with the recipe's loss. One record per iteration in RUN/mbrl.json, the CSV logs of
# every epoch in RUN/logs/, a checkpoint every iteration; resume=true continues exactly.
# It is train.yaml (recipe, env, model, method, meta_objective, profile and every train setting)
# plus the mbrl and planner nodes below.
defaults:
  - train                 # the train recipe: recipe=<env>/<method>, model, loss, optimizer, meta, split, ...
  - planner: landing      # the MPC planner (torchrl_bv/recipes/planner/*.yaml): landing (cem_warm, horizon 30) | cem_warm | cem | mppi
  - _self_

dataset:
  size: ${mbrl.initial_size}  # the starting dataset: the recipe's (the pilot's) of this size, from the cache

mbrl:
  iterations: 10          # collect-append-train iterations (a finished run is extended with a larger value)
  episodes: 5             # real MPC episodes per iteration (M)
  epochs: 10              # training epochs per iteration (E), continuing the epochs of the iterations before
  initial_size: 20000     # transitions of the starting dataset (whole episodes; the pilot's, see dataset.*); 0: random episodes
  initial_episodes: 10    # with initial_size=0: random-policy episodes the loop starts from (seeded by mbrl.seed)
  initial_epochs: 40      # epochs on the starting data before the first iteration (0: the first episodes fly an untrained model)
  noise: 0.0              # exploration: std of Gaussian noise on continuous actions, or the probability of a random move (discrete)
  max_steps: null         # steps per real episode at most; null = the environment's limit (LunarLander 1000, predator-prey 25)
  seed: ${seed}           # iteration i seeds the environment, the planner's draws and the noise with seed + 1 + i

planner:                  # cem_warm's own options; action_repeat (1 unless the preset sets it; landing: 5) is the preset's
  fill: repeat            # the step a shifted plan lacks: repeat (its last step again) | zero
  reset_std: true         # start every step from init_std (true) or from the refined std, shifted (false)
  init_std: 1.0           # std of the action sampling at a cold start (and at every step with reset_std)

hydra:
  help:                   # `torchrl-bv mbrl --help`
    app_name: torchrl-bv mbrl  # program name in the help text
    header: |             # first lines of the help
      torchrl-bv mbrl: online model-based RL with MPC on the recipe's world model (docs/usage.md).
      Example: torchrl-bv mbrl recipe=lunar_lander/spmo_mo mbrl.iterations=10 mbrl.episodes=5 mbrl.epochs=10
    footer: |-            # last lines of the help
      Continue a killed run with the same overrides plus resume=true, or: torchrl-bv mbrl RUN_DIR.
      Extend a finished run: torchrl-bv mbrl RUN_DIR mbrl.iterations=N. Curves: torchrl-bv report RUN_OR_SWEEP_DIR.
  job:
    name: mbrl            # Hydra job name (log file mbrl.log)
  run:
    dir: runs/mbrl/${hydra:runtime.choices.recipe}/${bv_run_name:${hydra:job.override_dirname}}  # one run
