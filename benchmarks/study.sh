#!/usr/bin/env bash
# The reference study at this machine's scale (docs/results.md): every sweep in order, each
# resumable (a rerun skips finished runs and resumes killed ones from their checkpoints).
#
#   bash benchmarks/study.sh OUT_DIR [PART ...]   # PART: ll pp lr optuna (default: all four)
#
# JOBS (default 2, one per core of a 2-core machine) runs go at once; SEEDS/GRID_SEEDS set
# how many seeds the w-grids and the other conditions get. The alpha grids (ll_grid, pp_grid)
# run as populations: one job per seed trains every alpha as one stacked model
# (population.alpha=[...], see docs/usage.md), writing one run directory per alpha.
set -euo pipefail
OUT=${1:?usage: study.sh OUT_DIR [ll pp lr optuna]}
shift
PARTS=${*:-ll pp lr optuna}
JOBS=${JOBS:-2}
W_SEEDS=${W_SEEDS:-5}     # seeds of the alpha-versus-w grids (95% CIs)
SEEDS=${SEEDS:-3}         # seeds of every other condition
LL=(dataset.size=20000 train.epochs=60)   # LunarLander: transitions, epochs
PP=(dataset.size=10000 train.epochs=20)   # predator-prey: environment steps, epochs

sweep() {
  local name=$1
  shift
  echo "== $name: $*"
  torchrl-bv sweep "$@" resume=true train.progress=false "hydra.launcher.n_jobs=$JOBS" \
    "hydra.sweep.dir=$OUT/$name"
}

for part in $PARTS; do
  case $part in
  ll)
    sweep ll_weighted study=lunar_lander_weighted "${LL[@]}" \
      'meta_objective.w=0,0.25,0.5,0.75,1' "seed=range($W_SEEDS)"
    sweep ll_grid study=lunar_lander_alpha_grid "${LL[@]}" "seed=range($SEEDS)"
    sweep ll_open_loop study=lunar_lander_open_loop "${LL[@]}" "seed=range($SEEDS)"
    sweep ll_frozen study=lunar_lander_weighted recipe=lunar_lander/spmo_mo "${LL[@]}" \
      meta.optimizer.lr=0 meta_objective.w=0.5 "seed=range($SEEDS)"
    ;;
  pp)
    sweep pp_weighted study=predator_prey_weighted "${PP[@]}" 'meta_objective.w=0,0.5,1' \
      "seed=range($W_SEEDS)"
    sweep pp_grid study=predator_prey_alpha_grid "${PP[@]}" 'population.alpha=[0,0.25,0.5,0.75,1]' \
      "seed=range($SEEDS)"
    sweep pp_open_loop study=predator_prey_open_loop "${PP[@]}" "seed=range($SEEDS)"
    sweep pp_frozen study=predator_prey_weighted recipe=predator_prey/spmo_mo "${PP[@]}" \
      meta.optimizer.lr=0 meta_objective.w=0.5 "seed=range($SEEDS)"
    ;;
  lr)
    sweep ll_meta_lr study=lunar_lander_weighted recipe=lunar_lander/spmo_mo "${LL[@]}" \
      meta.optimizer.lr=1e-3 'meta_objective.w=0,1' "seed=range($SEEDS)"
    ;;
  optuna)  # one study per seed, JOBS of them at once (each trial is one single-thread run)
    running=0
    for ((seed = 0; seed < SEEDS; seed++)); do
      torchrl-bv tune "$OUT/ll_optuna/seed=$seed" --trials 11 recipe=lunar_lander/spmo \
        "${LL[@]}" meta_objective.w=0.5 "seed=$seed" > "$OUT/ll_optuna_seed$seed.log" 2>&1 &
      if ((++running >= JOBS)); then
        wait -n
        ((running--))
      fi
    done
    wait
    ;;
  *)
    echo "unknown part $part" >&2
    exit 2
    ;;
  esac
done
