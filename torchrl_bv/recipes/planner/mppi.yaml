# torchrl's MPPIPlanner on the world model as a torchrl environment; the "advantage" of a
# candidate is its return over the horizon (torchrl_bv.envs.PlannedReturn, no value network).
name: mppi                # cem | mppi | cem_warm
horizon: 10               # imagined steps per candidate plan (torchrl planning_horizon)
population: 100           # candidate plans per iteration, rolled out as one batch (num_candidates)
iterations: 3             # refits of the Gaussian over action sequences (optim_steps)
elites: 10                # best candidates, weighted by exp(temperature * return) (top_k)
temperature: 0.1          # inverse temperature of the return weights (returns are in reward units)
particles: 1              # sampled trajectories per candidate, in one batch (PETS); 1: no particles
risk_q: 1.0               # a candidate scores the mean of its particles' worst risk_q of returns, (0, 1]
