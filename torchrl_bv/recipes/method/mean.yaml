# @package _global_
# Mean: the conventional mean negative log-likelihood.
method:
  name: mean              # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: Mean             # name of the method in reports
  meta: false             # no twin learners: the loss keeps its own coefficients
loss:
  _target_: torchrl_bv.objectives.MeanNLLLoss
