# @package _global_
# The README's first run: the reference recipe and the full default dataset (collected on
# first use), but 20 epochs instead of 200, so it finishes in a few minutes on a laptop.
# The meta-policy takes one step per epoch: at the reference meta lr (1e-4) 20 steps leave
# alpha-bar at its initial 0.5, so this profile uses 1e-2 to show alpha move. Not the study's
# numbers: the study is `profile=reference` (the default).
train:
  epochs: 20              # passes over the training split
meta:
  optimizer:
    lr: 1.0e-2            # meta-policy learning rate (reference: 1e-4)
