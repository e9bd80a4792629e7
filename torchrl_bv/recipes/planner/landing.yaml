# cem_warm sized to land LunarLander: with perfect dynamics (the Box2D oracle of
# torchrl_bv.envs.lunar_lander_oracle) it comes to rest in 9 of 10 episodes, 8 on the pad,
# where a 10-step horizon drifts out of the arena in every one (docs/planning.md section 8,
# benchmarks/bench_landing.py). The default planner of `torchrl-bv mbrl`.
# 3 x 30 = 90 batched model calls of 50 candidates per real step (cem_warm: 30 of 100).
name: cem_warm            # cem | mppi | cem_warm (the warm start: cem fails at this population)
horizon: 30               # imagined steps per candidate plan (0.6 s; 10 and 20 steps crash or leave the arena)
population: 50            # candidate plans per iteration, rolled out as one batch (num_candidates)
iterations: 3             # refits of the Gaussian over action sequences (optim_steps)
elites: 5                 # best candidates that refit it (top_k), <= population
temperature: 1.0          # (MPPI only) inverse temperature of the return weights
particles: 1              # sampled trajectories per candidate, in one batch (PETS); 1: no particles
risk_q: 1.0               # a candidate scores the mean of its particles' worst risk_q of returns, (0, 1]
action_repeat: 5          # (cem_warm only) steps each sampled perturbation is held for: 6 blocks over the horizon
