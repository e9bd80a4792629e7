# @package _global_
# lunar_lander x SPMO (see env/lunar_lander.yaml and method/spmo.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: spmo
