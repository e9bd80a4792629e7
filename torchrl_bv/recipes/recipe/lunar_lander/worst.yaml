# @package _global_
# lunar_lander x Worst (see env/lunar_lander.yaml and method/worst.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: worst
