# @package _global_
# lunar_lander x Mean (see env/lunar_lander.yaml and method/mean.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: mean
