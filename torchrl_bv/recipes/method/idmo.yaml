# @package _global_
# IDMO with a fixed alpha: L_mean + alpha * L_worst.
method:
  name: idmo              # loss family: mean | worst | idmo | spmo
  label: IDMO             # name of the method in reports
  meta: false             # alpha meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.IDMOLoss
  alpha: 0.5              # trade-off weight in [0, 1] (kept fixed)
