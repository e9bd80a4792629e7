# @package _global_
# IDMO+MO: IDMO whose alpha is meta-optimised while the model trains (twin learners).
method:
  name: idmo              # loss family: mean | worst | idmo | spmo
  label: IDMO+MO          # name of the method in reports
  meta: true              # alpha meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.IDMOLoss
  alpha: 0.5              # unused: every epoch the twins train with the meta-policy's alpha
