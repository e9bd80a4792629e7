# @package _global_
# predator_prey x SPMO+MO (see env/predator_prey.yaml and method/spmo_mo.yaml).
defaults:
  - override /env: predator_prey
  - override /method: spmo_mo
