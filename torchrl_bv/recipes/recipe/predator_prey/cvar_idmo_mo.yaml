# @package _global_
# predator_prey x CVaR-IDMO+MO (see env/predator_prey.yaml and method/cvar_idmo_mo.yaml).
defaults:
  - override /env: predator_prey
  - override /method: cvar_idmo_mo
