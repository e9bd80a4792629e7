# @package _global_
# CVaR-IDMO+MO: L_mean + alpha * CVaR_q, with alpha and q meta-optimised together (twins).
method:
  name: cvar_idmo         # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: CVaR-IDMO+MO     # name of the method in reports
  meta: true              # alpha and q meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.CVaRIDMOLoss
  alpha: 0.5              # not the training value: the twins train with values drawn from meta.policy
  q: 0.1                  # likewise
meta:
  policy:
    ranges:               # one Beta per coefficient of the loss
      alpha: [0.0, 1.0]
      q: [0.0, 1.0]
