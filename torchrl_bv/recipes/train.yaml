# torchrl-bv train: one world-model training run (the reference setup, docs/method.md section 4).
# Read it as the setup table of the study; every value can be overridden on the command line
# (`torchrl-bv train train.epochs=50 optimizer.lr=3e-4`), and the model, loss, meta-policy and
# meta-objective `_target_` nodes can be replaced by any class with a compatible signature
# (`model.activation_class.path=torch.nn.Tanh`, `loss._target_=my_pkg.MyLoss`), and so can the
# model's optimiser (`optimizer._target_=torch.optim.Adam`, see below).
defaults:
  - _bv_train_schema      # typed schema (torchrl_bv.experiment.schema): wrong types are refused
  - _self_
  - env: lunar_lander     # environment and dataset (set by the recipe)
  - model: ${env}         # world model, the one of the environment by default
  - method: spmo_mo       # loss family and meta-optimisation of alpha (set by the recipe)
  - recipe: lunar_lander/spmo_mo  # environment x method, e.g. recipe=predator_prey/mean
  - meta_objective: weighted      # what alpha is meta-optimised for: weighted | open_loop | open_loop_error | closed_loop
  - profile: reference    # budget: reference (200 epochs) | quick (README) | smoke (tests)
  - study: custom        # preset sweep grid of `torchrl-bv sweep`, e.g. study=lunar_lander_weighted

seed: 0                   # seeds the split, the model initialisation, mini-batches and the meta-policy

split:
  fractions: [0.7, 0.21, 0.09]  # train / validation / test shares of the transitions
  by: episode             # episode: whole episodes per split (open-loop windows never straddle); transition: random transitions
  seed: ${seed}           # seed of the split permutation

# World-model optimiser: `_target_` is a torch.optim.Optimizer class, the other keys are its
# keyword arguments (add some with `+`: `+optimizer.k_dof=inf` is t-Adam with Adam's first
# moment, `+optimizer.weight_decay=0.01`). The twins of a meta-optimised method are stepped as
# one stacked learner, so there it must be element-wise: t-Adam or torch.optim's Adam, AdamW,
# SGD, RMSprop, Adamax, NAdam, RAdam, Adagrad; the fixed-alpha methods take any optimiser.
optimizer:                # world-model optimiser (swap it: optimizer._target_=torch.optim.Adam)
  _target_: torchrl_bv.optim.TAdam  # t-Adam, Student-t robust Adam (Ilboudo et al., 2020), k_dof=1
  lr: 1.0e-4              # model learning rate

# More objectives scored on the validation split each epoch, logged as val_<name> beside
# val_meta; they do not influence training. The grid studies use them to score one fixed-alpha
# run under every w and H, e.g. `+val_objectives.h10={_target_:torchrl_bv.meta.OpenLoopNLL,horizon:10}`.
val_objectives: {}        # name -> meta-objective node (the _target_ form of meta_objective/)

meta:                     # meta-optimisation of alpha (only used when method.meta is true)
  policy:                 # Beta meta-policy over alpha from a 1x100 ReLU network with a learned constant input
    _target_: torchrl_bv.meta.BetaMetaPolicy
    init_mean: 0.5        # initial alpha-bar = E[pi]
    init_concentration: 4.0  # initial a + b of the Beta (Beta(2, 2) at alpha-bar 0.5)
    hidden_size: 100      # units of the hidden layer
    parametrization: mean_concentration  # network -> (logit of the mean, concentration); concentrations = the 0.1 form
    input_scale: 100.0    # initial constant input: sets how far one meta step moves alpha-bar (see docs/method.md)
  optimizer:              # meta-policy optimiser (always t-Adam; only lr can be changed)
    _target_: torchrl_bv.optim.TAdam
    lr: 1.0e-4            # meta learning rate
  entropy_coef: 0.0       # weight of an entropy bonus of the meta-policy (0 in the reference)
  warmup_epochs: 0        # epochs before the meta-policy starts to move
  num_samples: 1          # sample twins per meta round, each with its own alpha ~ pi (1 in the reference)
  meta_every: null        # mini-batches per meta round; null = one round per epoch (the reference)
  per_agent: false        # multi-agent: one alpha, meta-objective value and winner per agent (false: one shared alpha)

train:
  epochs: 200             # passes over the training split
  batch_size: 64          # transitions per mini-batch
  checkpoint_every: 1     # epochs between checkpoints (a killed run resumes from the last one)
  drop_last: false        # drop the incomplete last mini-batch of an epoch
  progress: true          # show a tqdm progress bar
  compile: false          # true: every mini-batch's step (model, loss, backward, t-Adam) as one torch.compile'd
                          # graph, compiled once per run: epochs in 0.42-0.49x the time on CPU after 10-60 s of compiling
                          # (benchmarks/README.md; a population's step of all members too: 0.54-0.65x at
                          # 11 members), equal to eager within 1e-4 but not bitwise; false by
                          # default so that runs stay bitwise those of the reference study (and smoke runs
                          # do not pay the compilation); falls back to eager (one log line) if it fails

eval:                     # final evaluation on the TEST split, written to results.json
  horizons: [1, 10]       # open-loop NLL horizons H, steps ahead (1: the one-step NLL); raw NLL
  num_sequences: 256      # windows per horizon (fewer if the split holds fewer)

# Several fixed-coefficient learners in one stacked pass: coefficient -> list of values, e.g.
# 'population.alpha=[0,0.1,0.2]' (quoted, with brackets) trains one model per alpha at once
# (the members see the mini-batches separate runs with this seed would see) and writes one
# complete run directory per member, alpha=0/, alpha=0.1/, ..., below the run directory, as a
# sweep over loss.alpha would; several keys give every combination. Any coefficient the loss
# declares (alpha, beta, q); fixed-coefficient recipes only (not a *_mo one). See docs/usage.md.
population: {}            # coefficient -> list of values; {}: one model (the loss's own values)

resume: false             # continue the run found in the run directory (from its last checkpoint)
threads: 1                # torch intra-op threads per run; the models are small, so one thread is fastest
                          # (and a sweep runs one run per core); 0 keeps torch's default (all cores)
device: cpu               # where the data, model, twins and test evaluation live: cpu | cuda | cuda:N | mps | auto
                          # (auto: cuda if available); cpu by default, so the numbers do not depend on the machine
logger: csv               # csv | tensorboard | wandb: the CSV logs (logs/train/scalars/, read by report, tune and
                          # resume) are always written; tensorboard or wandb also receive every scalar

hydra:
  help:                   # `torchrl-bv train --help`
    app_name: torchrl-bv train  # program name in the help text
    header: |             # first lines of the help
      torchrl-bv train: one world-model training run (torchrl_bv recipes; docs/usage.md).
      Example: torchrl-bv train recipe=lunar_lander/spmo_mo meta_objective=open_loop meta_objective.horizon=10 seed=3
    footer: |-            # last lines of the help
      Resume a killed run with the same overrides plus resume=true, or: torchrl-bv train RUN_DIR.
      Extend a finished run: torchrl-bv train RUN_DIR train.epochs=N (N above its epochs).
      Sweeps: torchrl-bv sweep key=a,b ... (hydra/launcher=local | ray_local | ray | slurm).
  output_subdir: null     # the .hydra/ record is written by the run itself, once it holds the run directory's lock
  job:
    name: train           # Hydra job name (log file train.log)
    chdir: false          # keep the working directory (relative dataset paths stay valid)
    config:
      override_dirname:   # the run directory is named after the overrides, so that
        kv_sep: "="       # the same command finds the same run again (resume)
        item_sep: ","     # between overrides in the directory name
        exclude_keys: [recipe, study, resume, threads, train.progress, device, logger]  # not part of the name
  run:
    dir: runs/${hydra:runtime.choices.recipe}/${bv_run_name:${hydra:job.override_dirname}}  # one run
  sweep:
    dir: sweeps/${hydra.runtime.choices.study}  # the same sweep command finds its runs again (resume)
    subdir: ${hydra.runtime.choices.recipe}/${bv_run_name:${hydra.job.override_dirname}}  # one run of the sweep
