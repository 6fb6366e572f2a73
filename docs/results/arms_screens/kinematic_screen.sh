#!/usr/bin/env bash
# Short screen of the kinematic-tree SMM-C (build_model("kinematic")) on the paper's four
# systems under the paper's protocol: N = 1024, seed 0, 300 epochs without early stopping,
# 4096 test transitions; the BBNN and the default SMM-C of the same budget beside it.
#   bash docs/results/arms_screens/kinematic_screen.sh    (one thread; writes *.json here)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
export OMP_NUM_THREADS=1
common=(--n-train 1024 --seed 0 --epochs 300 --patience 0 --n-test 4096 --no-progress)
run() {  # name system model
  [ -f "$here/screen_$1_$3.json" ] || hybridsmm generalization "${common[@]}" --system "$2" \
    --model "$3" --json "$here/screen_$1_$3.json"
}
for s in cartpole acrobot furuta double_cartpole; do
  for m in bbnn kinematic smmc; do run "$s" "$s" "$m"; done
done
