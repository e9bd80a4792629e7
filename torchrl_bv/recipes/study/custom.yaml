# @package _global_
# No preset grid: the sweep is what the command line gives (e.g. seed=0,1,2 meta_objective.w=0.2,0.8).
