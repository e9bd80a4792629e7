# torchrl-bv collect ENV [out=DIR] [size=N] [seed=S] [operator=scripted|keyboard] [overwrite=true]
# Collects a transition dataset; `torchrl-bv train` collects its own dataset when absent, so this
# is needed only for other sizes, seeds or operators (e.g. a person flying LunarLander).
defaults:
  - _bv_collect_schema    # typed schema (torchrl_bv.experiment.schema): wrong types are refused
  - _self_
  - env: lunar_lander     # lunar_lander | predator_prey (also given as the first argument)
  - override hydra/job_logging: stdout  # log to the console only (no collect.log next to the data)

out: null                 # dataset directory to create; null = the cache entry that `train` looks up
size: null                # transitions (LunarLander) / environment steps (predator-prey); null = env default
seed: null                # collection seed; null = the env default (dataset.seed)
operator: scripted        # scripted: the default operator; keyboard: you fly LunarLander with the arrow keys
overwrite: false          # replace an existing dataset directory
progress: true            # show a tqdm progress bar

hydra:
  job:
    name: collect         # Hydra job name
    chdir: false          # keep the working directory (relative out= paths stay valid)
  output_subdir: null     # no .hydra/ record next to the dataset
  run:
    dir: .                # collection writes only the dataset directory
