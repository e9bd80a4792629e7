# @package _global_
# lunar_lander x SPMO+MO (see env/lunar_lander.yaml and method/spmo_mo.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: spmo_mo
