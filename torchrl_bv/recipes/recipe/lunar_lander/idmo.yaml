# @package _global_
# lunar_lander x IDMO (see env/lunar_lander.yaml and method/idmo.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: idmo
