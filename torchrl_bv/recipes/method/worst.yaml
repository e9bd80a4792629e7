# @package _global_
# Worst: the largest per-sample loss of each mini-batch.
method:
  name: worst             # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: Worst            # name of the method in reports
  meta: false             # no twin learners: the loss keeps its own coefficients
loss:
  _target_: torchrl_bv.objectives.WorstNLLLoss
