# @package _global_
# lunar_lander x CVaR+MO (see env/lunar_lander.yaml and method/cvar_mo.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: cvar_mo
