"""VITaL pretraining: the loss against a direct reading of Algorithm 1, training on real bags,
checkpoints, resume, torchvision weights and DDP."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

from vital.models.encoders import ResNet18, load_torchvision_weights
from vital.models.pretraining.modeling_pretraining import VitalModel, contrastive_loss, load_encoders, retrieval_top1
from vital.models.pretraining.configuration_pretraining import make_config
from vital.training.pretrain import pretrain

FAST = ["steps=8", "val_every=4", "val_sets=2", "n_samples=5", "episodes_per_step=2",
        "image_size=32x48", "tactile_size=32x48"]


def algorithm_1(vision, touch, tau):
    """The loss exactly as Algorithm 1 writes it, with loops (vision (B, n, C, D), touch (B, n, D))."""
    total = 0.0
    b, n, c, _ = vision.shape
    for e in range(b):
        loss = 0.0
        for cam in range(c):
            sim = [[float(touch[e, i] @ vision[e, j, cam]) for j in range(n)] for i in range(n)]
            for i in range(n):
                sm1 = np.exp(sim[i][i] / tau) / sum(np.exp(sim[i][j] / tau) for j in range(n))
                sm2 = np.exp(sim[i][i] / tau) / sum(np.exp(sim[j][i] / tau) for j in range(n))
                loss -= (np.log(sm1) + np.log(sm2)) / (2 * n)
        total += loss
    return total / b


@pytest.mark.parametrize("tau", [1.0, 0.1])
def test_loss_is_algorithm_1(tau):
    torch.manual_seed(0)
    vision = nn.functional.normalize(torch.randn(2, 7, 3, 16, dtype=torch.float64), dim=-1)
    touch = nn.functional.normalize(torch.randn(2, 7, 16, dtype=torch.float64), dim=-1)
    assert contrastive_loss(vision, touch, tau).item() == pytest.approx(algorithm_1(vision.numpy(), touch.numpy(), tau), rel=1e-9)
    # perfectly aligned latents are retrieved every time
    assert retrieval_top1(touch[:, :, None].expand(-1, -1, 3, -1), touch) == 1.0


def test_no_batchnorm_anywhere():
    model = VitalModel()
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())
    norms = [m for m in model.modules() if isinstance(m, nn.GroupNorm)]
    assert norms and all(m.num_groups == m.num_channels // 16 for m in norms)


def torchvision_style_state_dict(encoder: ResNet18) -> dict:
    """What torchvision's resnet18().state_dict() holds, built from our names: BatchNorm buffers
    beside each norm layer and an fc layer."""
    state = {}
    for name, value in encoder.state_dict().items():
        state[name] = torch.randn_like(value)
        if name.endswith(".weight") and (".bn" in name or name.startswith("bn") or "downsample.1" in name):
            prefix = name[: -len("weight")]
            state[prefix + "running_mean"] = torch.zeros_like(value)
            state[prefix + "running_var"] = torch.ones_like(value)
            state[prefix + "num_batches_tracked"] = torch.tensor(0)
    state["fc.weight"], state["fc.bias"] = torch.randn(1000, 512), torch.randn(1000)
    return state


def test_a_torchvision_state_dict_loads_into_the_encoder(tmp_path):
    encoder = ResNet18()
    state = torchvision_style_state_dict(ResNet18())
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    dropped = load_torchvision_weights(encoder, path)
    assert "fc.weight" in dropped and "bn1.running_mean" in dropped
    assert torch.equal(encoder.layer3[1].bn2.weight, state["layer3.1.bn2.weight"])
    assert torch.equal(encoder.layer2[0].downsample[0].weight, state["layer2.0.downsample.0.weight"])
    with pytest.raises(ValueError, match="not a resnet18 state dict"):
        load_torchvision_weights(encoder, {"conv1.weight": state["conv1.weight"]})


def test_pretraining_lowers_the_loss_and_writes_a_loadable_checkpoint(small_bags, tmp_path):
    out = tmp_path / "enc.pt"
    metrics = pretrain(small_bags, make_config("cpu", FAST + ["steps=12", "val_every=6"]), out,
                       cache_dir=tmp_path / "cache", progress=False, log=lambda *a: None)
    assert metrics["val_loss_after"] < metrics["val_loss_before"]
    assert metrics["history"][-1]["train_loss"] < metrics["first_step_loss"]
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert {"retrieval_top1_before", "retrieval_top1_after", "chance"} <= set(written)
    blob = load_encoders(out)  # torch.load(weights_only=True) inside
    assert blob["config"].steps == 12 and blob["stats"]["tactile"]["std"][0] > 0
    ResNet18().load_state_dict(blob["vision_encoder"])
    torch.save({"something": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt is not a `vital pretrain` encoders file"):
        load_encoders(tmp_path / "other.pt")
    (tmp_path / "notes.pt").write_text("not a torch file")
    with pytest.raises(ValueError, match="encoders file .*notes.pt cannot be read"):
        load_encoders(tmp_path / "notes.pt")


def test_resume_continues_where_it_stopped(small_bags, tmp_path):
    cache = tmp_path / "cache"
    quiet = dict(cache_dir=cache, progress=False, log=lambda *a: None)
    straight = pretrain(small_bags, make_config("cpu", FAST), tmp_path / "a" / "enc.pt", **quiet)
    pretrain(small_bags, make_config("cpu", FAST + ["steps=4"]), tmp_path / "b" / "enc.pt", **quiet)
    resumed = pretrain(small_bags, make_config("cpu", FAST), tmp_path / "b" / "enc.pt", **quiet)
    a, b = load_encoders(tmp_path / "a" / "enc.pt"), load_encoders(tmp_path / "b" / "enc.pt")
    for name, value in a["vision_encoder"].items():
        assert torch.allclose(value, b["vision_encoder"][name], atol=1e-5), name
    assert resumed["val_loss_after"] == pytest.approx(straight["val_loss_after"], rel=1e-4)
    with pytest.raises(ValueError, match="another configuration"):
        pretrain(small_bags, make_config("cpu", FAST + ["temperature=0.5"]), tmp_path / "b" / "enc.pt", **quiet)


def test_bad_overrides_are_named():
    with pytest.raises(ValueError, match="key one of"):
        make_config("cpu", ["learning_rate=1"])
    with pytest.raises(ValueError, match="not a valid float"):
        make_config("cpu", ["temperature=warm"])
    with pytest.raises(ValueError, match="PretrainConfig.temperature"):
        make_config("cpu", ["temperature=0"])
    with pytest.raises(ValueError, match="valid profiles"):
        make_config("laptop")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_pretraining_matches_one_process(small_bags, tmp_path):
    """Two gloo processes sharing each global batch of 2 demonstrations train the encoders one process
    trains: the first loss, and after three synchronised updates the weights and the validation loss
    (a rank whose gradients were not averaged with the other's would step elsewhere)."""
    common = ["--bags", str(small_bags), "--profile", "cpu", "--cache", str(tmp_path / "cache"), "--steps", "3"]
    sets = [arg for s in FAST if not s.startswith("steps") for arg in ("--set", s)] + ["--set", "threads=1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    single = tmp_path / "one" / "enc.pt"
    subprocess.run([sys.executable, "-m", "vital", "pretrain", *common, *sets, "--out", str(single)],
                   check=True, env=env, capture_output=True, timeout=600)
    double = tmp_path / "two" / "enc.pt"
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2",
                    f"--master_port={free_port()}", "-m", "vital", "pretrain", *common, *sets, "--out", str(double)],
                   check=True, env=env, capture_output=True, timeout=600)
    one, two = (json.loads((path.parent / "metrics.json").read_text()) for path in (single, double))
    assert two["first_step_loss"] == pytest.approx(one["first_step_loss"], rel=1e-5)
    assert two["val_loss_after"] == pytest.approx(one["val_loss_after"], rel=1e-4)
    assert one["val_loss_after"] != pytest.approx(one["val_loss_before"], rel=1e-4)  # the updates changed something
    weights = [torch.load(path, weights_only=True) for path in (single, double)]
    for part in ("vision_encoder", "tactile_encoder"):
        for name, value in weights[0][part].items():
            torch.testing.assert_close(weights[1][part][name], value, rtol=1e-4, atol=1e-5, msg=f"{part}.{name}")
