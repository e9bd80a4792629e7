# @package _global_
# The README's first run: the reference recipe and the full default dataset (collected on
# first use), but 20 epochs instead of 200, so it finishes in a few minutes on a laptop.
# The meta-policy takes one step per epoch, and t-Adam's first steps are damped (its
# Student-t weight treats the first gradients as outliers): at the reference meta lr (1e-4)
# alpha-bar barely leaves 0.5 in 20 steps, so this profile uses 1e-3 to show it move
# (measured after 20 epochs: 0.98 / 0.50 / 0.65 at seeds 0 / 1 / 2). Not the study's
# numbers: the study is `profile=reference` (the default).
train:
  epochs: 20              # passes over the training split
meta:
  optimizer:
    lr: 1.0e-3            # meta-policy learning rate (reference: 1e-4)
