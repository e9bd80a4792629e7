# Local parallel processes (joblib/loky): the default launcher of `torchrl-bv sweep`.
defaults:
  - joblib
n_jobs: -1                # concurrent runs; -1 = one per CPU core
