# @package _global_
# The README's first run: the reference recipe and the full default dataset (collected on
# first use), but 20 epochs instead of 200, so it finishes in a few minutes on a laptop.
train:
  epochs: 20              # passes over the training split
