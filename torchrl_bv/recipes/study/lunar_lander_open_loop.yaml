# @package _global_
# Reference study, lunar_lander, open-loop meta-objective: the four methods of the comparison
# (Mean, Worst, IDMO+MO, SPMO+MO) for H = 1 and H = 10, 10 seeds each (80 runs).
defaults:
  - override /meta_objective: open_loop
hydra:
  sweeper:
    params:
      recipe: lunar_lander/mean,lunar_lander/worst,lunar_lander/idmo_mo,lunar_lander/spmo_mo  # methods compared
      meta_objective.horizon: 1,10  # H, steps ahead (1: the one-step NLL)
      seed: range(10)     # 10 seeds per condition
