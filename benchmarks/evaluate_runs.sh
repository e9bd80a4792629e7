# Sourced by study.sh and study_control.sh (not run on its own): closed-loop MPC episodes for
# every finished run below a directory, then the same episodes without a model.
#
#   evaluate_runs DIR [EVALUATE_OVERRIDE ...]
#
# Reads JOBS (evaluations at once, one torch thread each), EPISODES (per model, seeds
# 1000..1000+EPISODES-1) and the array EVAL_MORE (extra overrides). Runs flagged as diverged
# are evaluated too (include_diverged=true): they are models to rank like the others. A rerun
# skips finished evaluations and continues each unfinished one with its next episode.
evaluate_runs() {
  local dir=$1
  shift
  echo "== evaluate $dir: $*"
  find "$dir" -name results.json -not -path '*/.hydra/*' -printf '%h\n' | sort |
    xargs -r -P "$JOBS" -I{} sh -c 'torchrl-bv evaluate "$0" "$@" || echo "not evaluated: $0"' \
      {} "$@" include_diverged=true progress=false threads=1 "episodes=$EPISODES" \
      "${EVAL_MORE[@]}" 'yardsticks=[]'
  # the runs are done (each is skipped); the same episodes without a model
  torchrl-bv evaluate "$dir" "$@" include_diverged=true progress=false threads=1 \
    "episodes=$EPISODES" "${EVAL_MORE[@]}" 'yardsticks=[heuristic,random]'
}
