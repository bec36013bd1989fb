#!/usr/bin/env bash
# GPU figures in one go, on a fresh machine with a GPU, from the repo root (docs/benchmarks.md,
# "GPU (bench/gpu.sh)"):
#
#   bench/gpu.sh                      # install, collect 3 demos, benchmark; ONE JSON object on stdout
#   DEVICE=cpu PROFILE=cpu bench/gpu.sh   # dry run of the plumbing on a CPU (reuses .venv)
#   bench/gpu.sh install              # only the install step (and the torch / CUDA check)
#   bench/gpu.sh wheels DIR           # here, with a package index: Python 3.12 wheels for an offline install
#
# It installs the project into $VENV (skipped when that venv already runs vital), collects demos
# (`vital collect --task usb_plug --episodes 3 --height 240 --width 320`), then on $DEVICE at $PROFILE:
# `vital bench pretrain`, `vital bench train act` and `diffusion`, a 2-step `vital train` of each
# and `vital bench policy` on each checkpoint. Progress goes to stderr; stdout gets one JSON object
# (pretraining images/s, ACT / DP training samples/s, inference p50 / p95 ms, peak GPU memory of
# each, the GPU's name, torch's version, seconds per step of this script), also written to
# $OUT/gpu.json when OUT is set. The whole run is capped at $TIME_LIMIT seconds (default 470: it must
# fit in 8 minutes on an H100); on a timeout or a failed step the JSON says so in "error" and keeps
# the figures gathered so far.
#
# A CUDA request on a torch without CUDA is not benchmarked on the CPU: the JSON's "error" says so
# and the script exits 3.
#
# Settings (environment): DEVICE (cuda), PROFILE (paper), VENV (.venv), PYTHON (python3), WORK
# (runs/gpu_bench), TIME_LIMIT (470), EPISODES (3), HEIGHT x WIDTH (240 x 320), PRETRAIN_STEPS
# (10 on CUDA, 1 otherwise), TRAIN_STEPS (5 / 1: timed `bench train` steps), POLICY_STEPS (60 / 10),
# KEEP_BAGS (1: reuse WORK/bags from an earlier run), WHEELS (a folder of wheels: install with
# pip --no-index from it, for a machine without a package index; make it with `bench/gpu.sh wheels`),
# GL_DEBS (a folder of .debs, libegl1 and friends, to unpack where EGL is missing and apt cannot run).
set -euo pipefail
cd "$(dirname "$0")/.."
self=$PWD/bench/gpu.sh

DEVICE=${DEVICE:-cuda}
PROFILE=${PROFILE:-paper}
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
WORK=${WORK:-runs/gpu_bench}
TIME_LIMIT=${TIME_LIMIT:-470}
EPISODES=${EPISODES:-3}
HEIGHT=${HEIGHT:-240}
WIDTH=${WIDTH:-320}
if [[ $DEVICE == cuda* ]]; then small=0; else small=1; fi
PRETRAIN_STEPS=${PRETRAIN_STEPS:-$((small ? 1 : 10))}
TRAIN_STEPS=${TRAIN_STEPS:-$((small ? 1 : 5))}
POLICY_STEPS=${POLICY_STEPS:-$((small ? 10 : 60))}
WHEELS=${WHEELS:-}
export MUJOCO_GL=${MUJOCO_GL:-egl}
export PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-$MUJOCO_GL}
export PYTHONUNBUFFERED=1

log() { echo "gpu.sh: $*" >&2; }

# What collect / train / bench import: pyproject's dependencies less torch (the image's CUDA build is
# kept: pyproject pins the CPU build used on the CPU machines), the ROS 2 Jazzy wheels (cp311 only,
# and no benchmark here starts ROS), imageio-ffmpeg (videos) and websockets (VR teleop).
pipeline_requirements() {
  "$1" - <<'EOF'
import re, tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
skip = re.compile(r"^(torch|ros-jazzy-.*|imageio-ffmpeg|websockets)\b")
print("\n".join(d for d in deps if not skip.match(d)))
EOF
}

gl_libraries() {  # EGL for MuJoCo's offscreen rendering: apt only if missing and apt works
  # NVIDIA's EGL vendor file where a container mounts the driver outside glvnd's search path
  local vendor=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  if [[ -z ${__EGL_VENDOR_LIBRARY_FILENAMES:-} && -f $vendor ]] && ! ls /usr/share/glvnd/egl_vendor.d/*nvidia* >/dev/null 2>&1; then
    export __EGL_VENDOR_LIBRARY_FILENAMES=$vendor
  fi
  if ldconfig -p 2>/dev/null | grep -q 'libEGL\.so\.1'; then return 0; fi
  if [[ -n ${GL_DEBS:-} ]] && compgen -G "$GL_DEBS/*.deb" >/dev/null; then  # .debs brought along, no apt
    log "unpacking $GL_DEBS/*.deb for offscreen rendering"
    for f in "$GL_DEBS"/*.deb; do dpkg -x "$f" /; done
    ldconfig
    return 0
  fi
  local missing=()
  for p in libegl1 libgl1-mesa-dri; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  [[ ${#missing[@]} -eq 0 ]] && return 0
  local sudo=; [[ $(id -u) -eq 0 ]] || sudo=sudo
  if command -v apt-get >/dev/null && { [[ -z $sudo ]] || sudo -n true 2>/dev/null; }; then
    log "installing ${missing[*]} for offscreen rendering"
    { timeout 120 $sudo apt-get update -q && timeout 180 $sudo apt-get install -y -q "${missing[@]}"; } >&2 \
      || log "WARNING: apt could not install ${missing[*]}; rendering may fail"
  else
    log "WARNING: ${missing[*]} missing and apt unusable; rendering may fail"
  fi
}

install() {
  if [[ -x $VENV/bin/python ]] && "$VENV/bin/python" -c "import vital, torch, mujoco" 2>/dev/null; then
    log "using $VENV as it is (no install)"
    return 0
  fi
  # --system-site-packages: a GPU image's CUDA torch (and its numpy, opencv, ...) serve the venv.
  # Where $PYTHON is itself a venv's (images often keep torch in one), that venv's site-packages
  # serve it too, after the new venv's own (a .pth file).
  if [[ ! -x $VENV/bin/python ]]; then
    "$PYTHON" -m venv --system-site-packages "$VENV"
    "$PYTHON" -c 'import site, sys; sys.prefix != sys.base_prefix and print("\n".join(site.getsitepackages()))' \
      >"$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/_gpu_sh_parent.pth"
  fi
  local py=$VENV/bin/python pip=(-m pip install -q --disable-pip-version-check)
  [[ -n $WHEELS ]] && pip+=(--no-index --find-links "$WHEELS")
  # pyproject says requires-python <3.12 (for the cp311 ROS wheels) and GPU images ship 3.12:
  # --ignore-requires-python; --no-deps: the dependencies are chosen below. The build needs
  # setuptools>=77 (from the index or WHEELS, else the environment's); without it the checkout runs
  # from the source tree instead (PYTHONPATH), which is all the benchmarks need.
  "$py" "${pip[@]}" --ignore-requires-python --no-deps -e . >&2 \
    || "$py" "${pip[@]}" --ignore-requires-python --no-deps --no-build-isolation -e . >&2 \
    || log "WARNING: pip install -e . failed; running vital from the source tree"
  local missing
  missing=$(pipeline_requirements "$py" | "$py" -c '
import re, sys
from importlib.metadata import PackageNotFoundError, version
for spec in sys.stdin.read().split():
    try:
        version(re.split("[=<>!~ ]", spec)[0])
    except PackageNotFoundError:
        print(spec)')
  if [[ -n $missing ]]; then
    log "installing $(echo $missing)"
    # shellcheck disable=SC2086
    "$py" "${pip[@]}" $missing >&2
  fi
  if ! "$py" -c "import torch" 2>/dev/null; then
    log "no torch: installing pip's default (a CUDA build on Linux)"
    "$py" "${pip[@]}" torch >&2
  fi
}

wheels() {  # bench/gpu.sh wheels DIR: the pipeline's dependency closure as Python 3.12 x86-64 wheels
  local dir=${1:?usage: bench/gpu.sh wheels DIR} py=${VENV}/bin/python
  [[ -x $py ]] || py=$PYTHON
  # what a CUDA PyTorch image has already (and the biggest): left out, as are their own dependencies;
  # SKIP_WHEELS="" keeps them
  local skip=${SKIP_WHEELS-numpy pillow opencv-python-headless scipy matplotlib scikit-learn tensorboard}
  local requirements
  requirements=$(pipeline_requirements "$py" | "$py" -c '
import re, sys
skip = {re.sub("[-_.]+", "-", s).lower() for s in sys.argv[1:]}
for spec in sys.stdin.read().split():
    if re.sub("[-_.]+", "-", re.split("[=<>!~ ]", spec)[0]).lower() not in skip:
        print(spec)' $skip)
  mkdir -p "$dir"
  # shellcheck disable=SC2086
  "$py" -m pip download -q --only-binary=:all: --python-version 3.12 --implementation cp --abi cp312 \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d "$dir" $requirements "setuptools>=77"
  for name in $skip; do  # numpy and pillow come back as mujoco's and diffusers' dependencies
    name=${name//-/_}
    rm -f "$dir/${name,,}"-[0-9]*.whl
  done
  log "$(ls "$dir" | wc -l) wheels, $(du -sh "$dir" | cut -f1) in $dir; carry it and run WHEELS=$dir bench/gpu.sh"
}

probe() {  # torch, its CUDA, the GPU: $WORK/env.out
  "$VENV/bin/python" - "$DEVICE" >"$WORK/env.out" <<'EOF'
import json, sys
import torch
cuda = torch.cuda.is_available()
print(json.dumps({"torch": torch.__version__, "torch_cuda": torch.version.cuda, "cuda_available": cuda,
                  "gpu": torch.cuda.get_device_name(0) if cuda else None, "python": sys.version.split()[0]}))
EOF
  if command -v nvidia-smi >/dev/null; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader >"$WORK/nvidia_smi.out" 2>&1 || true
  fi
  if [[ $DEVICE == cuda* ]] && ! "$VENV/bin/python" -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then
    "$VENV/bin/python" -c "import torch; print(f'torch {torch.__version__} ' + (
        'is a CPU build: no CUDA' if torch.version.cuda is None else
        f'(CUDA {torch.version.cuda}) sees no GPU') + '; not benchmarking the CPU as the GPU')" >"$WORK/error.txt"
    log "ERROR: $(cat "$WORK/error.txt")"
    exit 3
  fi
}

step() {  # step NAME COMMAND...: its stdout to WORK/NAME.out, stderr to WORK/NAME.log, seconds noted
  local name=$1 start=$SECONDS rc=0
  shift
  log "$name: $*"
  "$@" >"$WORK/$name.out" 2>"$WORK/$name.log" || rc=$?
  echo "$name $((SECONDS - start))" >>"$WORK/seconds.txt"
  if [[ $rc -ne 0 ]]; then
    tail -n 20 "$WORK/$name.log" >&2
    echo "$name failed (exit $rc): $(grep -v '^\s*$' "$WORK/$name.log" | tail -n 1)" >"$WORK/error.txt"
    exit 1
  fi
}

run_all() {
  gl_libraries
  step install install
  probe
  local vital=("$VENV/bin/python" -m vital) bags=$WORK/bags cache=$WORK/cache
  export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}  # for a checkout pip could not install
  if [[ ${KEEP_BAGS:-0} == 1 && -d $bags/usb_plug ]]; then
    log "reusing $bags"
  else
    rm -rf "$bags"
    step collect "${vital[@]}" collect --task usb_plug --episodes "$EPISODES" --height "$HEIGHT" --width "$WIDTH" \
      --out "$bags"
  fi
  local on=(--profile "$PROFILE" --device "$DEVICE" --cache "$cache")
  step pretrain "${vital[@]}" bench pretrain --bags "$bags" "${on[@]}" --steps "$PRETRAIN_STEPS"
  for policy in act diffusion; do
    step "train_$policy" "${vital[@]}" bench train "$policy" --bags "$bags" "${on[@]}" --steps "$TRAIN_STEPS" --json
    step "checkpoint_$policy" "${vital[@]}" train "$policy" --bags "$bags" --modality visuotactile "${on[@]}" \
      --steps 2 --set val_every=2 --set val_samples=8 --no-tensorboard --out "$WORK/$policy.pt"
    step "policy_$policy" "${vital[@]}" bench policy --policy "$WORK/$policy.pt" --steps "$POLICY_STEPS" \
      --device "$DEVICE" --json
  done
}

gather() {  # gather RC: the one JSON object, from whatever WORK holds
  local python=$PYTHON
  command -v "$python" >/dev/null || python=$VENV/bin/python
  "$python" - "$WORK" "$1" "$TIME_LIMIT" "$DEVICE" "$PROFILE" "$SECONDS" <<'EOF'
import json, sys
from pathlib import Path

work, rc, limit, device, profile, seconds = Path(sys.argv[1]), int(sys.argv[2]), *sys.argv[3:]

def read(name):
    try:
        return json.loads((work / f"{name}.out").read_text())
    except (OSError, ValueError):
        return None

env = read("env") or {}
error = (work / "error.txt").read_text().strip() if (work / "error.txt").is_file() else None
if rc == 124:
    error = f"timed out after {limit} s (TIME_LIMIT); figures so far kept"
elif rc and not error:
    error = f"exit {rc}"
smi = work / "nvidia_smi.out"
pre = read("pretrain")
result = {
    "device": device, "profile": profile,
    "plumbing_check_only": not device.startswith("cuda"),
    "error": error,
    "gpu": env.get("gpu"), "nvidia_smi": smi.read_text().strip() if smi.is_file() else None,
    "torch": env.get("torch"), "torch_cuda": env.get("torch_cuda"), "cuda_available": env.get("cuda_available"),
    "python": env.get("python"),
    "pretrain": pre and {k: pre.get(k) for k in ("images_per_second", "seconds_per_step", "images_per_step",
                                                 "image_size", "peak_gpu_memory_mb", "peak_rss_mb", "device")},
    "train": {}, "inference": {},
}
for policy in ("act", "diffusion"):
    train, infer = read(f"train_{policy}"), read(f"policy_{policy}")
    result["train"][policy] = train and {
        # the training loop's rate on CUDA (no stage synchronisations); the stage split's elsewhere
        "samples_per_second": train.get("loop_samples_per_second") or train.get("samples_per_second"),
        "stage_split_samples_per_second": train.get("samples_per_second"),
        **{k: train.get(k) for k in ("loop_samples_per_second", "batch_size", "ms_per_step", "stages_ms",
                                     "parameters", "peak_gpu_memory_mb", "peak_rss_mb", "device")}}
    result["inference"][policy] = infer and {
        "p50_ms": infer.get("p50_ms"), "p95_ms": infer.get("p95_ms"),
        "alone_p50_ms": infer["alone"]["p50_ms"], "alone_p95_ms": infer["alone"]["p95_ms"],
        **{k: infer.get(k) for k in ("steps", "peak_gpu_memory_mb", "device")}}
times = work / "seconds.txt"
result["seconds"] = dict((n, int(s)) for n, s in (line.split() for line in times.read_text().splitlines())) \
    if times.is_file() else {}
result["total_seconds"] = int(seconds)
print(json.dumps(result, indent=2))
EOF
}

case ${1:-} in
  wheels) shift; wheels "$@"; exit ;;
  install) gl_libraries; install; mkdir -p "$WORK"; probe; cat "$WORK/env.out"; exit ;;
  _inner) run_all; exit ;;
  "") ;;
  *) echo "usage: bench/gpu.sh [install | wheels DIR]" >&2; exit 2 ;;
esac

mkdir -p "$WORK"
# an earlier run's checkpoints too: `vital train` would resume them rather than train
rm -rf "$WORK"/*.out "$WORK"/*.log "$WORK/error.txt" "$WORK/seconds.txt" "$WORK"/*.pt "$WORK"/*.pt.* "$WORK"/*.csv
rc=0
timeout -k 15 "$TIME_LIMIT" bash "$self" _inner || rc=$?
json=$(gather "$rc")
echo "$json"
if [[ -n ${OUT:-} ]]; then  # the JSON, and every step's log for a post-mortem
  mkdir -p "$OUT"
  echo "$json" >"$OUT/gpu.json"
  tar -czf "$OUT/gpu_logs.tar.gz" -C "$WORK" $(cd "$WORK" && ls *.log *.out seconds.txt error.txt 2>/dev/null) || true
fi
exit "$rc"
