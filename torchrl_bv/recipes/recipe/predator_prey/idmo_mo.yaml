# @package _global_
# predator_prey x IDMO+MO (see env/predator_prey.yaml and method/idmo_mo.yaml).
defaults:
  - override /env: predator_prey
  - override /method: idmo_mo
