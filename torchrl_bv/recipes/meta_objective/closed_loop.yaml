# Closed-loop meta-objective (beyond the paper): every twin plans with MPC on its own model in
# the REAL environment for `episodes` seeded episodes; the value is minus their mean score, so
# lower is better as for every meta-objective. All twins of a meta round fly the same episodes
# (episode i of round r starts from seed + r * episodes + i), each round new ones. Costly: see
# the logged meta_env_steps and meta_planning_seconds (docs/method.md, "Closed loop").
_target_: torchrl_bv.meta.ClosedLoopScore
_convert_: all            # pass planner, operator and env_kwargs as plain dicts
env: ${env}               # the recipe's environment (its registry entry: real env, planning reward, score)
episodes: 4               # K >= 1, real episodes per twin and meta round
seed: 1000000             # episode seeds of round r: seed + r * K + i (far from evaluate's 1000 + i)
max_steps: 200            # steps per episode at most (caps LunarLander's 1000; predator-prey stops at 25)
score: return             # episode metric averaged over the K episodes (predator-prey return = 10 x captures)
maximize: true            # a higher score is better, so the value is -mean(score); false: +mean(score)
sample: false             # imagine with samples of the predicted Gaussian (true) or its mean (false)
operator: ${dataset.operator}      # the scripted partner of the planner (predator-prey's prey): the data's
env_kwargs: ${dataset.env_kwargs}  # the run's world options: non-default ones are refused (reward layout)
planner:                  # the MPC planner (recipes/planner/cem.yaml with a smaller population)
  name: cem               # cem | mppi | cem_warm
  horizon: 10             # imagined steps per candidate plan
  population: 50          # candidate plans per iteration, rolled out as one batch
  iterations: 3           # refits of the Gaussian over action sequences: 3 x 10 = 30 model calls per real step
  elites: 5               # best candidates that refit it, <= population
  temperature: 1.0        # (MPPI only) inverse temperature of the return weights
  particles: 1            # sampled trajectories per candidate (PETS); 1: no particles
  risk_q: 1.0             # a candidate scores the mean of its particles' worst risk_q of returns, (0, 1]
