# @package _global_
# CVaR+MO: the CVaR loss whose level q is meta-optimised while the model trains (twins).
method:
  name: cvar              # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: CVaR+MO          # name of the method in reports
  meta: true              # q meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.CVaRNLLLoss
  q: 0.5                  # not the training value: the twins train with levels drawn from meta.policy
meta:
  policy:
    ranges:               # the meta-policy's hyperparameters, each a coefficient of the loss
      q: [0.0, 1.0]       # with meta.per_agent=true: one q per agent instead
