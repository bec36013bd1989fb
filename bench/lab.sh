#!/usr/bin/env bash
# The simulated lab's benchmarks, one after another (run on a quiet machine): bench/lab.sh OUT_DIR
set -euo pipefail
out=${1:?usage: bench/lab.sh OUT_DIR}
vital=${VITAL:-.venv/bin/vital}
mkdir -p "$out"
for task in usb_plug rect_stack cube_stack; do
  "$vital" bench sim --task "$task" --json > "$out/sim_$task.json"
done
"$vital" bench gelsight --json > "$out/gelsight_train.json"
"$vital" bench gelsight --pad test --json > "$out/gelsight_test.json"
"$vital" bench operators --episodes 50 --json > "$out/operators.json"
"$vital" bench operators --task usb_plug --episodes 50 --noise 0.0025 --json > "$out/operators_usb_noise.json"
"$vital" bench operators --task usb_plug --episodes 50 --blind --json > "$out/operators_usb_blind.json"
"$vital" bench operators --task usb_plug --episodes 50 --blind --noise 0.0025 --json > "$out/operators_usb_blind_noise.json"
echo "wrote $out"
