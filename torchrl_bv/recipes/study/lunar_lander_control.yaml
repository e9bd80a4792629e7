# @package _global_
# Which offline objective predicts control (issue #18), lunar_lander: the four methods of the
# comparison (Mean, Worst, IDMO+MO, SPMO+MO), 3 seeds (12 runs); the fixed-alpha grid is the
# same preset with recipe=lunar_lander/spmo and a loss.alpha sweep on the command line
# (benchmarks/study_control.sh runs both, then torchrl-bv evaluate). Every run tracks every
# offline objective (eq. 17 at w = 0, 0.5, 1 and eq. 18 at H = 1, 10, utopia-shifted and
# raw, and the open-loop error at H = 1, 10) on the validation split (val_<name>) and on
# the test split (results.json: meta_objective_<name>); benchmarks/bench_control_alignment.py
# ranks them against the closed-loop scores of evaluation.json. The meta-objective of IDMO+MO and
# SPMO+MO is the open-loop NLL at H = 10 (as the closed-loop study of docs/results.md §6).
defaults:
  - override /meta_objective: open_loop
meta_objective:
  horizon: 10             # H of the meta-optimised methods' meta-objective (eq. 18)
val_objectives:           # scored on the validation split every epoch, logged as val_<name>
  w0:                     # eq. 17 at w = 0: the mean validation loss, utopia-shifted
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.0                # weight of the worst validation NLL
  w05:                    # eq. 17 at w = 0.5, utopia-shifted
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.5                # weight of the worst validation NLL
  w1:                     # eq. 17 at w = 1: the worst validation loss, utopia-shifted
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 1.0                # weight of the worst validation NLL
  w0_raw:                 # eq. 17 at w = 0 on the raw NLL (shift=none): the mean NLL
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.0                # weight of the worst validation NLL
    shift: none           # no utopia shift
  w05_raw:                # eq. 17 at w = 0.5 on the raw NLL
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 0.5                # weight of the worst validation NLL
    shift: none           # no utopia shift
  w1_raw:                 # eq. 17 at w = 1 on the raw NLL: the worst NLL
    _target_: torchrl_bv.meta.WeightedMeanWorst
    w: 1.0                # weight of the worst validation NLL
    shift: none           # no utopia shift
  h1:                     # eq. 18, open-loop NLL at H = 1, utopia-shifted
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 1            # steps ahead
    num_sequences: 256    # windows sampled, as meta_objective=open_loop (the same estimate)
  h10:                    # eq. 18 at H = 10, utopia-shifted
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 10           # steps ahead
    num_sequences: 256    # windows sampled, as meta_objective=open_loop (the same estimate)
  h1_raw:                 # eq. 18 at H = 1 on the raw NLL
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 1            # steps ahead
    num_sequences: 256    # windows sampled, as meta_objective=open_loop (the same estimate)
    shift: none           # no utopia shift
  h10_raw:                # eq. 18 at H = 10 on the raw NLL
    _target_: torchrl_bv.meta.OpenLoopNLL
    horizon: 10           # steps ahead
    num_sequences: 256    # windows sampled, as meta_objective=open_loop (the same estimate)
    shift: none           # no utopia shift
  err1:                   # open-loop error at H = 1: the raw-space MSE of the one-step mean
    _target_: torchrl_bv.meta.OpenLoopError
    horizon: 1            # mean steps rolled out before the scored state
    num_sequences: 256    # windows sampled, as the open-loop NLL
  err10:                  # open-loop error at H = 10: the MSE of the 10-step mean rollout
    _target_: torchrl_bv.meta.OpenLoopError
    horizon: 10           # mean steps rolled out before the scored state
    num_sequences: 256    # windows sampled, as the open-loop NLL
hydra:
  sweeper:
    params:
      recipe: lunar_lander/mean,lunar_lander/worst,lunar_lander/idmo_mo,lunar_lander/spmo_mo  # methods compared
      seed: range(3)      # 3 seeds per method
