# @package _global_
# lunar_lander x IDMO+MO (see env/lunar_lander.yaml and method/idmo_mo.yaml).
defaults:
  - override /env: lunar_lander
  - override /method: idmo_mo
