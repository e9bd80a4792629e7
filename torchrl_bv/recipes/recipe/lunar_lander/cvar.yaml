# @package _global_
# lunar_lander x CVaR (see env/lunar_lander.yaml and method/cvar.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: cvar
