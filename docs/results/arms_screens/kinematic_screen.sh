#!/usr/bin/env bash
# Short screen of the kinematic-tree SMM-C (build_model("kinematic")) beyond the arms study:
# three arms the library has no preset for (example-robot-data's Unitree Z1, 7 joints of
# which 6 actuated; UFactory xArm7, 7 joints; the SO-101 hobby arm, 6 joints, 10 N·m),
# under the limits protocol, and the paper's four systems under the paper's protocol; N =
# 1024, seed 0, 300 epochs without early stopping, 4096 test transitions; the BBNN and the
# default SMM-C of the same budget beside it.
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
for pair in "z1:z1_description/urdf/z1.urdf" "xarm7:xarm_description/urdf/xarm7.urdf" \
            "so101:so_arm_description/urdf/so101.urdf"; do
  name="${pair%%:*}"
  path="$(python -c "from hybridsmm.systems import example_robot_urdf as e; print(e('${pair#*:}'))")"
  for m in bbnn kinematic; do run "$name" "$path" "$m"; done
done
