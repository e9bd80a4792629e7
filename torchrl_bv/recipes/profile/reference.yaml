# @package _global_
# The reference budget of the study (docs/method.md, section 4): the values of train.yaml as they are.
