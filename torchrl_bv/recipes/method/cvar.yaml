# @package _global_
# CVaR with a fixed level: the mean of the worst q-fraction of each mini-batch
# (q <= 1/batch_size is Worst, q = 1 is Mean).
method:
  name: cvar              # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: CVaR             # name of the method in reports
  meta: false             # no twin learners: the loss keeps its own coefficients
loss:
  _target_: torchrl_bv.objectives.CVaRNLLLoss
  q: 0.1                  # CVaR level in [0, 1] (kept fixed)
