#!/usr/bin/env bash
# `vital train` at the cpu profile, an older commit against the working tree, in one run, alternating
# (ABAB), so that both see the same machine. Prints one JSON line per run: samples/s of the whole
# training loop (batches, forward, backward, optimiser; from the checkpoint's metrics).
#
#   bench/train_old_vs_new.sh OLD_COMMIT BAGS [POLICY] [MODALITY] [STEPS] [ROUNDS]
#   bench/train_old_vs_new.sh fe2089e /tmp/speedbags/usb_plug act visuotactile 60 2
#
# Run it alone on the machine: another process on two cores halves every figure.
set -euo pipefail
old=$1 bags=$2 policy=${3:-act} modality=${4:-visuotactile} steps=${5:-60} rounds=${6:-2}
root=$(cd "$(dirname "$0")/.." && pwd)
python=${PYTHON:-$root/.venv/bin/python}
work=$(mktemp -d)
trap 'git -C "$root" worktree remove --force "$work/old" >/dev/null 2>&1 || true; rm -rf "$work"' EXIT
git -C "$root" worktree add -q --detach "$work/old" "$old"
cache="$work/cache"

run() {  # label tree
    local out="$work/$1_$RANDOM.pt"
    (cd "$2" && PYTHONPATH="$2" "$python" -m vital train "$policy" --bags "$bags" --modality "$modality" \
        --profile cpu --steps "$steps" --set "val_every=$steps" --set val_samples=8 --cache "$cache" \
        --out "$out" >/dev/null 2>&1)
    "$python" - "$1" "$out" <<'EOF'
import json, sys, torch
metrics = json.loads(torch.load(sys.argv[2] + ".resume.pt", weights_only=True)["metrics"])  # the rate is added last
print(json.dumps({"code": sys.argv[1], "samples_per_second": round(metrics["samples_per_second"], 2)}))
EOF
}

run warmup "$root" >/dev/null  # fills the episode cache, so that no timed run decodes bags
for _ in $(seq "$rounds"); do
    run "old:$old" "$work/old"
    run new "$root"
done
