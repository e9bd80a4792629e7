# @package _global_
# predator_prey x Mean (see env/predator_prey.yaml and method/mean.yaml).
defaults:
  - override /env: predator_prey
  - override /method: mean
