# @package _global_
# Reference study, predator_prey, weighted meta-objective: learned alpha versus w
# (w from 0 to 1 in steps of 0.05) for IDMO+MO and SPMO+MO, 10 seeds each (420 runs).
defaults:
  - override /meta_objective: weighted
hydra:
  sweeper:
    params:
      recipe: predator_prey/idmo_mo,predator_prey/spmo_mo  # methods compared
      meta_objective.w: 0.0,0.05,0.1,0.15,0.2,0.25,0.3,0.35,0.4,0.45,0.5,0.55,0.6,0.65,0.7,0.75,0.8,0.85,0.9,0.95,1.0  # w from 0 to 1, step 0.05
      seed: range(10)     # 10 seeds per condition
