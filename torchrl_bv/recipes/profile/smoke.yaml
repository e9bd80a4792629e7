# @package _global_
# Tiny budget for the tests: a few hundred transitions and 2 epochs.
dataset:
  size: 1500              # transitions collected when the dataset is absent
train:
  epochs: 2               # passes over the training split
  progress: false         # no progress bar
eval:
  num_sequences: 8        # windows per horizon
