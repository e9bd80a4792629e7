# @package _global_
# SPMO with a fixed alpha: max(L_mean, alpha * L_worst) + beta * (L_mean + alpha * L_worst).
method:
  name: spmo              # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: SPMO             # name of the method in reports
  meta: false             # no twin learners: the loss keeps its own coefficients
loss:
  _target_: torchrl_bv.objectives.SPMOLoss
  alpha: 0.5              # trade-off weight in [0, 1] (kept fixed)
  beta: 1.0e-4            # weight of the augmentation term
