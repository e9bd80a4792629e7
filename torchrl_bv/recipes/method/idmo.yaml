# @package _global_
# IDMO with a fixed alpha: L_mean + alpha * L_worst.
method:
  name: idmo              # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: IDMO             # name of the method in reports
  meta: false             # no twin learners: the loss keeps its own coefficients
loss:
  _target_: torchrl_bv.objectives.IDMOLoss
  alpha: 0.5              # trade-off weight in [0, 1] (kept fixed)
