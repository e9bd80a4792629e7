#!/usr/bin/env bash
# The reference study at this machine's scale (docs/results.md): every sweep in order, each
# resumable (a rerun skips finished runs and resumes killed ones from their checkpoints).
#
#   bash benchmarks/study.sh OUT_DIR [PART ...]     # PART: ll | pp | lr | optuna (default: all)
#
# Environment: JOBS (concurrent runs, default 2: one per core of a 2-core machine).
set -euo pipefail
OUT=${1:?usage: study.sh OUT_DIR [ll pp lr optuna]}
shift
PARTS=${*:-ll pp lr optuna}
JOBS=${JOBS:-2}
LL=(dataset.size=20000 train.epochs=60)   # LunarLander scale
PP=(dataset.size=10000 train.epochs=40)   # predator-prey scale
SEEDS='seed=range(5)'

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
    sweep ll_weighted study=lunar_lander_weighted "${LL[@]}" 'meta_objective.w=0,0.25,0.5,0.75,1' "$SEEDS"
    sweep ll_grid study=lunar_lander_alpha_grid "${LL[@]}" "$SEEDS"
    sweep ll_open_loop study=lunar_lander_open_loop "${LL[@]}" "$SEEDS"
    sweep ll_frozen_w study=lunar_lander_weighted recipe=lunar_lander/spmo_mo "${LL[@]}" \
      meta.optimizer.lr=0 meta_objective.w=0.5 "$SEEDS"
    sweep ll_frozen_h study=lunar_lander_open_loop recipe=lunar_lander/spmo_mo "${LL[@]}" \
      meta.optimizer.lr=0 meta_objective.horizon=10 "$SEEDS"
    ;;
  pp)
    sweep pp_weighted study=predator_prey_weighted "${PP[@]}" 'meta_objective.w=0,0.25,0.5,0.75,1' "$SEEDS"
    sweep pp_grid study=predator_prey_alpha_grid "${PP[@]}" 'seed=range(3)'
    sweep pp_open_loop study=predator_prey_open_loop "${PP[@]}" "$SEEDS"
    sweep pp_frozen_w study=predator_prey_weighted recipe=predator_prey/spmo_mo "${PP[@]}" \
      meta.optimizer.lr=0 meta_objective.w=0.5 "$SEEDS"
    ;;
  lr)
    sweep ll_meta_lr study=lunar_lander_weighted recipe=lunar_lander/spmo_mo "${LL[@]}" \
      meta.optimizer.lr=1e-3 'meta_objective.w=0,0.25,0.5,0.75,1' 'seed=range(3)'
    ;;
  optuna)
    for seed in 0 1 2 3 4; do
      torchrl-bv tune "$OUT/ll_optuna/seed=$seed" --trials 11 recipe=lunar_lander/spmo \
        "${LL[@]}" meta_objective.w=0.5 "seed=$seed"
    done
    ;;
  *) echo "unknown part $part" >&2; exit 2 ;;
  esac
done
