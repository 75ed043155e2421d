#!/usr/bin/env bash
# The screen of docs/results.md "Why the paper's learner stops at 43-52 %": each candidate of
# candidates.txt trained on the seeds of one base, then its headline, greedy evaluation and
# diagnosis written under results/paper95/SCALE/NAME/.
#   experiments/paper95/screen.sh SCALE [NAME ...]
# SCALE: "a" (the quick preset, 16 seeds from base 5000) or "b" (Table II shortened to 2000
# episodes, 8 seeds from base 6000). One single-threaded worker (PJRT_NPROC=1, --devices 1).
set -euo pipefail
cd "$(dirname "$0")/../.."
scale=${1:?scale a or b}; shift
case $scale in
  a) base=(--preset quick --seeds 16 --seed 5000); linear=(--eps-decay 5.9933e-05) ;;
  # Table II with 2000 episodes: ε decays 25x faster per step, so that it reaches its
  # 50 000-episode value (0.0175) at the run's end; everything else is Table II's.
  b) base=(--preset paper --episodes 2000 --eps-decay 1e-06 --chunk-episodes 250 --seeds 8 --seed 6000)
     linear=() ;;
  *) echo "error: SCALE $scale: allowed a or b" >&2; exit 2 ;;
esac
want=("$@")
grep -v '^#' experiments/paper95/candidates.txt | while IFS='|' read -r name flags; do
  name=$(echo "$name" | xargs)
  if [ ${#want[@]} -gt 0 ] && [[ ! " ${want[*]} " =~ " $name " ]]; then continue; fi
  # shellcheck disable=SC2206
  extra=($flags)
  if [[ " ${extra[*]} " =~ " linear " ]]; then extra+=("${linear[@]}"); fi
  run=runs/paper95-$scale/$name out=results/paper95/$scale/$name
  mkdir -p "$out"
  if [ ! -f "$run/params.msgpack" ]; then
    PJRT_NPROC=1 python -m train.dqn "${base[@]}" "${extra[@]}" --devices 1 --no-plot \
      --no-progress --out "runs/paper95-$scale" --name "$name" --overwrite > "$out/train.log" 2>&1
  fi
  cp "$run/manifest.json" "$out/manifest.json"
  python -m figures.headline "$run" > "$out/headline.json"
  python -m train.evaluate "$run" > "$out/evaluate.json"
  python -m train.diagnose "$run" > "$out/diagnose.json"
  echo "$name done"
done
