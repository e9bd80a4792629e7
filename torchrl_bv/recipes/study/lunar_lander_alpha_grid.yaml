# @package _global_
# Grid-search baseline, lunar_lander: SPMO with a fixed alpha from 0 to 1 in steps of 0.1, 10 seeds
# (110 runs, trained as 10 populations of 11 members). Each run is trained once and scored under every meta-objective of the reference
# study: val_meta is eq. 17 at w = 0.5, and val_objectives logs eq. 17 at w = 0 and w = 1
# (eq. 17 is linear in w, so the two give every w exactly) and the open-loop NLL at H = 1, 10.
# `torchrl-bv report` groups these runs by alpha and draws them against the meta-optimised alpha.
defaults:
  - override /meta_objective: weighted
val_objectives:           # scored on the validation split every epoch, logged as val_<name>
  w0:                     # eq. 17 at w = 0: the mean validation loss
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.0                # weight of the worst validation NLL
  w1:                     # eq. 17 at w = 1: the worst validation loss
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 1.0                # weight of the worst validation NLL
  h1:                     # open-loop meta-objective at H = 1
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 1            # steps ahead
    num_sequences: 256    # windows sampled, as meta_objective=open_loop (the same estimate)
  h10:                    # open-loop meta-objective at H = 10
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 10           # steps ahead
    num_sequences: 256    # windows sampled, as meta_objective=open_loop (the same estimate)
hydra:
  sweeper:
    params:
      recipe: lunar_lander/spmo  # fixed-alpha SPMO
      # the grid of alpha: one population per seed, its 11 members trained as one stacked
      # model (one run directory per member, alpha=0.0/ ... alpha=1.0/, below the job's)
      population.alpha: "[0.0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0]"
      seed: range(10)     # 10 seeds per alpha
