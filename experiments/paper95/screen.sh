#!/usr/bin/env bash
# The screen of docs/results.md "Why the paper's learner stops at 43-52 %": each candidate of
# candidates.txt trained on the seeds of one base, then its headline, greedy evaluation and
# diagnosis written under results/paper95/SCALE/NAME/.
#   experiments/paper95/screen.sh SCALE [NAME ...]
# SCALE: "a" (the quick preset, 16 seeds from base 5000, one run) or "b" (Table II shortened
# to 2000 episodes: one run per seed, base seeds 6000, 6001, ... (SEEDS=8 of them), each
# --seeds 1, so that every finished seed is kept on its own; results/paper95/b/NAME/sBASE/).
# One single-threaded worker (PJRT_NPROC=1, --devices 1).
set -euo pipefail
cd "$(dirname "$0")/../.."
scale=${1:?scale a or b}; shift
case $scale in
  a) base=(--preset quick --seeds 16 --seed 5000); linear=(--eps-decay 5.9933e-05) ;;
  # Table II with 2000 episodes: ε decays 25x faster per step, so that it reaches its
  # 50 000-episode value (0.0175) at the run's end; everything else is Table II's.
  b) base=(--preset paper --episodes 2000 --eps-decay 1e-06 --chunk-episodes 250 --seeds 1)
     linear=() ;;
  *) echo "error: SCALE $scale: allowed a or b" >&2; exit 2 ;;
esac
want=("$@")
one() {  # NAME RUN_DIR RESULTS_DIR [MORE FLAGS]: train (unless finished), then measure
  local name=$1 run=$2 out=$3; shift 3
  if [ -f "$out/diagnose.json" ] && [ -z "${RERUN:-}" ]; then  # measured and committed
    echo "$name $out kept (RERUN=1 trains it again)"; return
  fi
  mkdir -p "$out"
  if [ ! -f "$run/params.msgpack" ]; then
    PJRT_NPROC=1 python -m train.dqn "${base[@]}" "${extra[@]}" "$@" --devices 1 --no-plot \
      --no-progress --out "$(dirname "$run")" --name "$(basename "$run")" --overwrite \
      > "$out/train.log" 2>&1
  fi
  cp "$run/manifest.json" "$out/manifest.json"
  python -m figures.headline "$run" > "$out/headline.json"
  python -m train.evaluate "$run" > "$out/evaluate.json"
  python -m train.diagnose "$run" > "$out/diagnose.json"
  echo "$name $out done"
}
grep -v '^#' experiments/paper95/candidates.txt | while IFS='|' read -r name flags; do
  name=$(echo "$name" | xargs)
  if [ ${#want[@]} -gt 0 ] && [[ ! " ${want[*]} " =~ " $name " ]]; then continue; fi
  # shellcheck disable=SC2206
  extra=($flags)
  if [[ " ${extra[*]} " =~ " linear " ]]; then extra+=("${linear[@]}"); fi
  if [ "$scale" = a ]; then
    one "$name" runs/paper95-a/$name results/paper95/a/$name
  else
    for i in $(seq 0 $((${SEEDS:-8} - 1))); do
      one "$name" runs/paper95-b/$name/s$((6000 + i)) results/paper95/b/$name/s$((6000 + i)) \
        --seed $((6000 + i))
    done
  fi
done
