# CEM warm-started from the previous step's plan shifted by one step (torchrl_bv.envs.WarmCEMPlanner);
# torchrl's CEMPlanner starts every step from scratch. Its own options (action_repeat, fill, reset_std,
# init_std) are keys of `torchrl-bv mbrl` (recipes/mbrl.yaml); evaluate takes action_repeat (default 1) only.
name: cem_warm            # cem | mppi | cem_warm
horizon: 10               # imagined steps per candidate plan (torchrl planning_horizon)
population: 100           # candidate plans per iteration, rolled out as one batch (num_candidates)
iterations: 3             # refits of the Gaussian over action sequences (optim_steps)
elites: 10                # best candidates that refit it (top_k), <= population
temperature: 1.0          # (MPPI only) inverse temperature of the return weights
particles: 1              # sampled trajectories per candidate, in one batch (PETS); 1: no particles
risk_q: 1.0               # a candidate scores the mean of its particles' worst risk_q of returns, (0, 1]
