#!/usr/bin/env bash
# Which offline objective predicts control (issue #18): trains, per environment, a grid over
# fixed alpha (SPMO, each seed's grid trained as one population: population.alpha=[...]) and
# the four methods Mean, Worst, IDMO+MO, SPMO+MO (study preset
# <env>_control: every run tracks every offline objective, results.json holds each one on
# the test split as meta_objective_<name>), then flies closed-loop MPC episodes with every
# model (torchrl-bv evaluate, evaluation.json beside each results.json). Resumable: a rerun
# skips finished runs, resumes killed ones from their checkpoints, and continues each
# evaluation with its next episode.
#
#   bash benchmarks/study_control.sh OUT_DIR [PART ...]   # PART: ll pp (default: both)
#   python benchmarks/bench_control_alignment.py OUT_DIR/ll OUT_DIR/pp --json OUT_DIR/alignment.json
#
# Layout: OUT_DIR/<part>/grid (SPMO, one run per alpha and seed), OUT_DIR/<part>/methods,
# OUT_DIR/<part>/yardsticks/<env>/{heuristic,random} (the same episodes without a model).
# JOBS (default 2, one per core of a 2-core machine) runs or evaluations go at once, each
# with one torch thread (threads=1, the recipes' default). Scale, as study.sh:
# predator-prey dataset.size=10000 train.epochs=20; LunarLander dataset.size=20000
# train.epochs=60. Episodes: EPISODES (20) per model on seeds 1000..1019 with the default
# CEM planner (recipes/planner/cem.yaml); LunarLander capped at LL_MAX_STEPS (400) steps
# (gymnasium's limit is 1000; the heuristic pilot lands within 251 steps on these seeds),
# predator-prey at its own 25 steps. Runs flagged as diverged are evaluated too
# (include_diverged=true): they are models to rank like the others.
#
# Knobs (environment variables): JOBS, SEEDS (3), GRID (the fixed alphas, default
# 0,0.25,0.5,0.75,1), EPISODES, LL_MAX_STEPS, LL_TRAIN / PP_TRAIN (the scale overrides
# above), TRAIN_EXTRA (more train overrides, e.g. profile=smoke), EVAL_EXTRA (more evaluate
# overrides, e.g. planner.horizon=20). A tiny smoke of the whole chain:
#
#   SEEDS=1 GRID=0,1 EPISODES=2 LL_MAX_STEPS=30 LL_TRAIN="dataset.size=1500 train.epochs=2" \
#     TRAIN_EXTRA=profile=smoke bash benchmarks/study_control.sh /tmp/control_smoke ll
set -euo pipefail
OUT=${1:?usage: study_control.sh OUT_DIR [ll pp]}
shift
PARTS=${*:-ll pp}
JOBS=${JOBS:-2}
SEEDS=${SEEDS:-3}
GRID=${GRID:-0,0.25,0.5,0.75,1}
EPISODES=${EPISODES:-20}
LL_MAX_STEPS=${LL_MAX_STEPS:-400}
read -r -a LL <<< "${LL_TRAIN:-dataset.size=20000 train.epochs=60}"
read -r -a PP <<< "${PP_TRAIN:-dataset.size=10000 train.epochs=20}"
read -r -a TRAIN_MORE <<< "${TRAIN_EXTRA:-}"
read -r -a EVAL_MORE <<< "${EVAL_EXTRA:-}"

sweep() {
  local dir=$1
  shift
  echo "== train $dir: $*"
  torchrl-bv sweep "$@" "${TRAIN_MORE[@]}" "seed=range($SEEDS)" resume=true \
    train.progress=false "hydra.launcher.n_jobs=$JOBS" "hydra.sweep.dir=$dir"
}

# shellcheck source=benchmarks/evaluate_runs.sh
source "$(dirname "$0")/evaluate_runs.sh"

for part in $PARTS; do
  case $part in
  ll)
    sweep "$OUT/ll/grid" study=lunar_lander_control recipe=lunar_lander/spmo "population.alpha=[$GRID]" \
      "${LL[@]}"
    sweep "$OUT/ll/methods" study=lunar_lander_control "${LL[@]}"
    evaluate_runs "$OUT/ll" "max_steps=$LL_MAX_STEPS"
    ;;
  pp)
    sweep "$OUT/pp/grid" study=predator_prey_control recipe=predator_prey/spmo \
      "population.alpha=[$GRID]" "${PP[@]}"
    sweep "$OUT/pp/methods" study=predator_prey_control "${PP[@]}"
    evaluate_runs "$OUT/pp"
    ;;
  *)
    echo "unknown part $part (expected ll or pp)" >&2
    exit 2
    ;;
  esac
done
