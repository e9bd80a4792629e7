# @package _global_
# Mean: the conventional mean negative log-likelihood.
method:
  name: mean              # loss family: mean | worst | idmo | spmo
  label: Mean             # name of the method in reports
  meta: false             # alpha meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.MeanNLLLoss
