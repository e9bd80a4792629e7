# @package _global_
# predator_prey x CVaR+MO (see env/predator_prey.yaml and method/cvar_mo.yaml).
defaults:
  - override /env: predator_prey
  - override /method: cvar_mo
