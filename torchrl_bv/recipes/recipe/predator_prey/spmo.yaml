# @package _global_
# predator_prey x SPMO (see env/predator_prey.yaml and method/spmo.yaml).
defaults:
  - override /env: predator_prey
  - override /method: spmo
