# @package _global_
# Reference study, predator_prey, open-loop meta-objective: the four methods of the comparison
# (Mean, Worst, IDMO+MO, SPMO+MO) for H = 1 and H = 10, 10 seeds each (80 runs).
defaults:
  - override /meta_objective: open_loop
hydra:
  sweeper:
    params:
      recipe: predator_prey/mean,predator_prey/worst,predator_prey/idmo_mo,predator_prey/spmo_mo  # methods compared
      meta_objective.horizon: 1,10  # H, steps ahead (1: the one-step NLL)
      seed: range(10)     # 10 seeds per condition
