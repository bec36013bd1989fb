"""`vital bench ... --device`: the training benchmark on the CPU reports where it ran, and a CUDA request
on a machine without CUDA is a one-line error naming the device."""

import json
import subprocess
import sys

import pytest
import torch

# small enough to time a step in seconds on a CPU (tests/test_policies.py's TINY)
TINY_ACT = ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "hidden_dim=64", "feedforward_dim=128",
            "encoder_layers=1", "decoder_layers=1", "heads=4", "horizon=10", "threads=2"]


def _bench_train(bags, cache, device: str) -> subprocess.CompletedProcess:
    sets = [arg for value in TINY_ACT for arg in ("--set", value)]
    return subprocess.run([sys.executable, "-m", "vital", "bench", "train", "act", "--bags", str(bags), "--steps", "1",
                           "--cache", str(cache), *sets, "--device", device, "--json"],
                          capture_output=True, text=True, timeout=120)


def test_bench_train_on_the_cpu_says_so(small_bags, tmp_path):
    done = _bench_train(small_bags, tmp_path / "cache", "cpu")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["device"] == "cpu"
    assert result["gpu"] is None
    assert result["peak_gpu_memory_mb"] is None
    assert result["loop_samples_per_second"] is None  # measured on CUDA only
    assert result["samples_per_second"] > 0
    assert set(result["stages_ms"]) == {"data", "encoders_forward", "head_forward", "encoders_backward",
                                        "head_backward", "optimiser"}


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_bench_train_refuses_cuda_without_it_in_one_line(small_bags, tmp_path):
    done = _bench_train(small_bags, tmp_path / "cache", "cuda")
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        f"vital: error: device 'cuda': CUDA is not available on this machine (torch {torch.__version__}, "
        "built without CUDA)"]
