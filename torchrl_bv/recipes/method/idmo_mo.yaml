# @package _global_
# IDMO+MO: IDMO whose alpha is meta-optimised while the model trains (twin learners).
method:
  name: idmo              # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: IDMO+MO          # name of the method in reports
  meta: true              # alpha meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.IDMOLoss
  alpha: 0.5              # not the training value: the twins train with alphas drawn from meta.policy
