# @package _global_
# predator_prey x CVaR (see env/predator_prey.yaml and method/cvar.yaml).
defaults:
  - override /env: predator_prey
  - override /method: cvar
