# @package _global_
# Worst: the largest per-sample loss of each mini-batch.
method:
  name: worst             # loss family: mean | worst | idmo | spmo
  label: Worst            # name of the method in reports
  meta: false             # alpha meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.WorstNLLLoss
