# `torchrl-bv sweep --help`: the CLI selects it (hydra/help=sweep). The help of train.yaml
# (hydra.help.header/footer) names `torchrl-bv train`; this template does not use them.
defaults:
  - default
template: |
  torchrl-bv sweep: a Hydra multirun of `torchrl-bv train` runs over a grid of overrides (docs/usage.md, section 2).
  Example: torchrl-bv sweep recipe=lunar_lander/mean,lunar_lander/spmo_mo seed=0,1,2 hydra/launcher=ray_local
  Preset grids of the reference study: torchrl-bv sweep study=lunar_lander_weighted (study/ below).

  == Configuration groups ==
  Compose your configuration from those groups (group=option)

  $APP_CONFIG_GROUPS

  == Config ==
  The configuration of every run; override anything (foo.bar=value), a,b,c sweeps over values

  $CONFIG

  Resumable: the same command again skips finished runs and continues killed ones (resume=true is the default).
  Launchers: hydra/launcher=local (default, parallel processes) | ray_local | ray (a Ray cluster:
  hydra.launcher.ray.init.address=HEAD_IP:6379) | slurm (hydra.launcher.partition=...). Hydra's flags: --hydra-help.
