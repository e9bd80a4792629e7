#!/usr/bin/env bash
# The reference study at this machine's scale (docs/results.md): every sweep in order, each
# resumable (a rerun skips finished runs and resumes killed ones from their checkpoints).
#
#   bash benchmarks/study.sh OUT_DIR [PART ...]   # PART: ll pp lr optuna (default: all four), paper
#
# JOBS (default 2, one per core of a 2-core machine) runs go at once; SEEDS/GRID_SEEDS set
# how many seeds the w-grids and the other conditions get. The alpha grids (ll_grid, pp_grid)
# run as populations: one job per seed trains every alpha as one stacked model
# (population.alpha=[...], see docs/usage.md), writing one run directory per alpha.
#
# PART paper is the study at the paper's scale (the recipes' defaults: LunarLander 70,394
# transitions, predator-prey 30,000 steps, 200 epochs), PAPER_LL_SEEDS (5) and PAPER_PP_SEEDS
# (3) seeds, every cell on the same seeds so that methods compare paired by seed:
#   weighted   IDMO+MO, SPMO+MO at w = 0, 0.5, 1 (eq. 17, utopia-shifted: the paper's form)
#   grid       the fixed-alpha grids of SPMO and IDMO, alpha = 0, 0.1, ..., 1, one population
#              per seed and loss
#   open_loop  Mean, Worst, IDMO+MO, SPMO+MO with eq. 18 at H = 1 and 10
#   raw_w      IDMO+MO, SPMO+MO at w = 0.5 with shift=none (the raw NLL)
#   raw_h10    IDMO+MO, SPMO+MO at H = 10 with shift=none
# then the closed-loop columns: EPISODES (20) CEM episodes with every final model
# (LunarLander capped at LL_MAX_STEPS, 400, steps), as study_control.sh does. Every cell is
# its own sweep directory under OUT_DIR/paper/<env>/, so that finished cells can be committed
# while later ones run. PAPER_EXTRA adds train overrides to every cell; a smoke of the chain:
#
#   PAPER_LL_SEEDS=1 PAPER_PP_SEEDS=1 EPISODES=1 LL_MAX_STEPS=20 \
#     PAPER_EXTRA="profile=smoke dataset.size=1500 train.epochs=1" bash benchmarks/study.sh /tmp/p paper
set -euo pipefail
OUT=${1:?usage: study.sh OUT_DIR [ll pp lr optuna paper]}
shift
PARTS=${*:-ll pp lr optuna}
JOBS=${JOBS:-2}
W_SEEDS=${W_SEEDS:-5}     # seeds of the alpha-versus-w grids (95% CIs)
SEEDS=${SEEDS:-3}         # seeds of every other condition
LL=(dataset.size=20000 train.epochs=60)   # LunarLander: transitions, epochs
PP=(dataset.size=10000 train.epochs=20)   # predator-prey: environment steps, epochs
EPISODES=${EPISODES:-20}
LL_MAX_STEPS=${LL_MAX_STEPS:-400}
EVAL_MORE=()
# shellcheck source=benchmarks/evaluate_runs.sh
source "$(dirname "$0")/evaluate_runs.sh"

paper_cells() {  # paper_cells ENV SEEDS: the five cells of one environment at the recipes' scale
  local env=$1 seeds=$2
  local mo="recipe=$env/idmo_mo,$env/spmo_mo"
  local -a more=("seed=range($seeds)")
  read -r -a extra <<< "${PAPER_EXTRA:-}"
  more+=("${extra[@]}")
  sweep "paper/$env/weighted" "study=${env}_weighted" "$mo" 'meta_objective.w=0,0.5,1' "${more[@]}"
  sweep "paper/$env/grid" "study=${env}_alpha_grid" "recipe=$env/spmo,$env/idmo" "${more[@]}"
  sweep "paper/$env/open_loop" "study=${env}_open_loop" "${more[@]}"
  sweep "paper/$env/raw_w" "study=${env}_weighted" "$mo" meta_objective.w=0.5 \
    meta_objective.shift=none "${more[@]}"
  sweep "paper/$env/raw_h10" "study=${env}_open_loop" "$mo" meta_objective.horizon=10 \
    meta_objective.shift=none "${more[@]}"
}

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
  paper)
    paper_cells lunar_lander "${PAPER_LL_SEEDS:-5}"
    paper_cells predator_prey "${PAPER_PP_SEEDS:-3}"
    evaluate_runs "$OUT/paper/lunar_lander" "max_steps=$LL_MAX_STEPS"
    evaluate_runs "$OUT/paper/predator_prey"
    ;;
  *)
    echo "unknown part $part" >&2
    exit 2
    ;;
  esac
done
