# @package _global_
# predator_prey x Worst (see env/predator_prey.yaml and method/worst.yaml).
defaults:
  - override /env: predator_prey
  - override /method: worst
