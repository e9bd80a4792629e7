# @package _global_
# predator_prey x IDMO (see env/predator_prey.yaml and method/idmo.yaml).
defaults:
  - override /env: predator_prey
  - override /method: idmo
