# torchrl-bv evaluate RUN_OR_SWEEP_DIR [planner=cem|mppi|cem_warm] [episodes=20] [key=value ...]
# Closed-loop episodes in the real environment with model-predictive control on each trained
# world model (torchrl_bv.envs): results in evaluation.json beside each run's results.json,
# read by `torchrl-bv report`. Resumable per episode; episode i uses seed + i for every model.
defaults:
  - _bv_evaluate_schema   # typed schema (torchrl_bv.experiment.evaluate_schema): wrong types are refused
  - _self_
  - planner: cem          # planner settings (torchrl_bv/recipes/planner/*.yaml)
  - override hydra/job_logging: stdout  # log to the console only

dir: null                 # a run directory or a sweep directory (also the first argument)
episodes: 20              # closed-loop episodes per model
seed: 1000                # episode i starts from env.reset(seed=seed + i), the same for every model
max_steps: null           # steps per episode; null = the environment's limit (LunarLander 1000, predator-prey 25)
sample: false             # imagine with samples of the predicted Gaussian (true) or its mean (false)
horizons: [1, 10]         # open-loop NLL horizons of the model along each executed trajectory
yardsticks: []            # also evaluate policies without a model on the same seeds: heuristic, random
include_diverged: false   # also evaluate runs whose results.json records a divergence
overwrite: false          # replace an evaluation.json written with other settings
progress: true            # a tqdm bar over the episodes
threads: 1                # torch intra-op threads; 0 keeps torch's default
device: cpu               # where the world models plan: cpu | cuda | cuda:N | mps | auto (the real environment stays on the CPU)

hydra:
  help:                   # `torchrl-bv evaluate --help`
    app_name: torchrl-bv evaluate  # program name in the help text
    header: |             # first lines of the help
      torchrl-bv evaluate: closed-loop MPC episodes with every trained model of a run or sweep (docs/usage.md, section 5).
      Example: torchrl-bv evaluate sweeps/lunar_lander_open_loop planner=cem episodes=20 yardsticks=[heuristic,random]
    footer: |-            # last lines of the help
      Keys of interest: planner=cem|mppi|cem_warm, planner.horizon, planner.population, planner.iterations, planner.elites,
      planner.particles, planner.risk_q, planner.action_repeat (cem_warm), planner=landing (docs/planning.md section 8),
      episodes, seed, max_steps, sample, yardsticks, include_diverged, overwrite. Run it again to continue.
  job:
    name: evaluate        # Hydra job name
    chdir: false          # keep the working directory (relative paths stay valid)
  output_subdir: null     # no .hydra/ record
  run:
    dir: .                # evaluate writes only evaluation.json files
