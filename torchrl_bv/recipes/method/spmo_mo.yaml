# @package _global_
# SPMO+MO: SPMO whose alpha is meta-optimised while the model trains (twin learners).
method:
  name: spmo              # loss family: mean | worst | idmo | spmo | cvar | cvar_idmo
  label: SPMO+MO          # name of the method in reports
  meta: true              # alpha meta-optimised by the twin learners
loss:
  _target_: torchrl_bv.objectives.SPMOLoss
  alpha: 0.5              # not the training value: the twins train with alphas drawn from meta.policy
  beta: 1.0e-4            # weight of the augmentation term
