"""ACT and Diffusion Policy: shapes, a training step, checkpoints, ensembling, the noise schedule,
overfitting real demonstrations and rolling out in the lab."""

import dataclasses
import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
from diffusers import DDPMScheduler

from sim_bridge import Lab, LabConfig
from vital.data.dataset import Preprocessing, load_episodes
from vital.models.policies import POLICIES
from vital.models.policies.act.modeling_act import TemporalEnsembler
from vital.models.policies.augment import random_shift
from vital.models.policies.base import PAPER_MODALITIES as MODALITIES
from vital.models.policies.diffusion.modeling_diffusion import make_scheduler
from vital.training.train import checkpoint_config, load_policy, make_config, policy_stats, save_policy, train, windows

# small enough to train in seconds on a CPU
TINY = {
    "act": ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "hidden_dim=64", "feedforward_dim=128",
            "encoder_layers=1", "decoder_layers=1", "heads=4", "horizon=10", "dropout=0.0", "threads=2"],
    "diffusion": ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "down_dims=32,64",
                  "step_embed_dim=32", "horizon=8", "n_action_steps=4", "warmup_steps=10", "threads=2"],
}


@pytest.fixture(scope="module")
def episodes(small_bags, tmp_path_factory):
    config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"])
    return load_episodes(small_bags, Preprocessing.of(config), tmp_path_factory.mktemp("cache"))


def build(name, modality, episodes, extra=()):
    config = make_config(name, "cpu", modality, overrides=TINY[name] + list(extra))
    return POLICIES[name](config, policy_stats(episodes, config.horizon)), config


@pytest.mark.parametrize("name", list(POLICIES))
@pytest.mark.parametrize("modality", MODALITIES)
def test_shapes_and_one_training_step(name, modality, episodes):
    torch.manual_seed(0)
    policy, config = build(name, modality, episodes)
    assert hasattr(policy, "tactile_encoder") == config.uses_tactile
    assert bool(policy.vision_encoders()) == config.uses_vision
    batch = windows(episodes, [(0, 0), (1, 30), (2, len(episodes[2]) - 2)], config)
    assert batch["action_is_pad"][2].sum() == config.horizon - 2
    loss, info = policy(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    before = [p.detach().clone() for p in policy.parameters()]
    optimiser = torch.optim.AdamW(policy.optim_groups())
    loss.backward()
    optimiser.step()
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters()))
    policy.eval()
    chunk = policy.predict_chunk(batch)
    assert chunk.shape == (3, config.horizon, 4) and torch.isfinite(chunk).all()


def relative_action_case(name, relative, episodes):
    """A policy with or without relative_actions, a batch of two windows, the statistics its action
    encoding uses, and what it encodes (the goals, relative to the window's EE when ``relative``)."""
    torch.manual_seed(0)
    policy, config = build(name, "visuotactile", episodes, [f"relative_actions={relative}"])
    batch = windows(episodes, [(0, 0), (1, 30)], config)
    encoded = batch["action"].clone()
    if relative:
        encoded[..., :3] -= batch["state"][:, None, :3]
    return policy, config, batch, policy.stats["relative" if relative else "goal"], encoded


@pytest.mark.parametrize("relative", [True, False])
def test_act_predicts_goals_relative_to_the_ee_or_in_the_world_frame(relative, episodes):
    policy, config, batch, stats, encoded = relative_action_case("act", relative, episodes)
    mean, std = torch.tensor(stats["mean"]), torch.tensor(stats["std"])
    torch.testing.assert_close(policy._target_actions(batch), (encoded - mean) / std)
    with torch.no_grad():  # a head that predicts 0.5 (normalised) whatever it reads
        policy.action_head.weight.zero_()
        policy.action_head.bias.fill_(0.5)
    policy.eval()
    goal = (0.5 * std + mean).expand(2, config.horizon, 4).clone()
    if relative:
        goal[..., :3] += batch["state"][:, None, :3]
    torch.testing.assert_close(policy.predict_chunk(batch), goal)


@pytest.mark.parametrize("relative", [True, False])
def test_diffusion_denoises_goals_relative_to_the_ee_or_in_the_world_frame(relative, episodes):
    """DP's action encoding: [-1, 1] over the relative chunks' min / max (goal xyz - the
    observation's EE xyz) or over the world-frame goals', and back to world-frame goals."""
    policy, config, batch, stats, encoded = relative_action_case("diffusion", relative, episodes)
    low, high = torch.tensor(stats["min"]), torch.tensor(stats["max"])
    unit = policy._to_unit(batch["action"], batch["state"])
    torch.testing.assert_close(unit, 2 * (encoded - low) / (high - low).clamp_min(1e-6) - 1)
    assert unit.abs().max() <= 1 + 1e-5  # training chunks fill the range, never leave it
    torch.testing.assert_close(policy._from_unit(unit, batch["state"]), batch["action"])
    # a sample of zeros is the range's centre, placed at the EE when relative
    centre = ((low + high) / 2).expand(2, config.horizon, 4).clone()
    if relative:
        centre[..., :3] += batch["state"][:, None, :3]
    torch.testing.assert_close(policy._from_unit(torch.zeros_like(unit), batch["state"]), centre)


def test_diffusion_films_split_computes_the_unsplit_condition():
    """DP's FiLM split (the global part once per re-plan, the step part per denoising step) gives
    Linear(Mish([step embedding, global condition])) of Diffusion Policy's block, unsplit."""
    from vital.models.policies.diffusion.modeling_diffusion import ConditionalResidualBlock1D

    torch.manual_seed(0)
    block = ConditionalResidualBlock1D(4, 16, step_dim=8, cond_dim=12, kernel=5, groups=8)
    x, step, cond = torch.randn(3, 4, 10), torch.randn(3, 8), torch.randn(3, 12)
    film = block.film(torch.cat([step, cond], dim=-1))  # the unsplit condition
    scale, bias = film.unsqueeze(-1).chunk(2, dim=1)
    expected = block.block2(scale * block.block1(x) + bias) + block.residual(x)
    torch.testing.assert_close(block(x, step, block.global_film(cond)), expected)


def test_a_seeded_episode_of_diffusion_policy_replays(episodes):
    """reset(seed) seeds DP's denoising noise: the same seed gives the same goals whatever torch's
    global generator did in between (a trial replays from its seed), another seed other goals."""
    torch.manual_seed(0)
    policy, config = build("diffusion", "visuotactile", episodes)
    policy.eval()
    rng = np.random.default_rng(0)
    obs = {"images": {c: rng.integers(0, 255, (48, 64, 3), np.uint8) for c in config.cameras},
           "tactile": rng.normal(0, 1, (240, 320, 3)).astype(np.float32), "ee_pos": np.array([0.5, 0, 0.2]),
           "gripper_width": 0.02}

    def episode(seed, scramble):
        torch.manual_seed(scramble)  # whatever ran before this episode
        policy.reset(seed)
        return np.stack([policy.select_action(obs) for _ in range(2 * config.n_action_steps)])

    first = episode(7, scramble=1)
    np.testing.assert_array_equal(episode(7, scramble=2), first)
    assert not np.allclose(episode(8, scramble=1), first)
    assert not np.allclose(episode(None, scramble=1), episode(None, scramble=2))  # unseeded: the global noise


@pytest.mark.parametrize("modality", ["visuotactile", "vision"])
def test_per_position_token_projection_reads_each_cell_with_its_own_map(modality, episodes):
    torch.manual_seed(0)
    shared, config = build("act", modality, episodes)
    torch.manual_seed(0)
    per_cell, _ = build("act", modality, episodes, ["token_projection=per_position"])
    cells = len(config.cameras) * len(per_cell.image_positions)  # 2 cameras x (1 x 2) cells at 32 x 48
    assert per_cell.image_proj.weight.shape == (cells, 512, config.hidden_dim)
    batch = windows(episodes, [(0, 0), (1, 30)], config)
    h, w = 1, len(per_cell.image_positions)
    maps = torch.rand(2, 1, 512, 1, 1).expand(2, len(config.cameras), 512, h, w)  # the same in every cell
    for policy, same in ((shared, True), (per_cell, False)):  # shared: tokens differ only by their positions
        tokens = (policy._feature_tokens(maps, policy.image_proj, policy.image_positions)
                  - policy.image_positions).flatten(1, 2)
        assert torch.allclose(tokens, tokens[:, :1].expand_as(tokens), atol=1e-5) == same
    # cell i's token is cell i's own linear map of its features
    with torch.no_grad():
        per_cell.image_proj.weight[1].zero_()
        per_cell.image_proj.bias[1].fill_(3.0)
    tokens = per_cell._feature_tokens(maps, per_cell.image_proj, per_cell.image_positions).flatten(1, 2)
    torch.testing.assert_close(tokens[:, 1], 3.0 + per_cell.image_positions[1].expand(2, -1))  # camera 0, cell 1
    loss, _ = per_cell(batch)
    loss.backward()
    assert per_cell.image_proj.weight.grad.abs().sum(dim=(1, 2)).gt(0).all()  # every cell's map learns
    with pytest.raises(ValueError, match="built for 4 map cells, given 6"):
        per_cell._feature_tokens(torch.rand(1, 2, 512, 1, 3), per_cell.image_proj, per_cell.image_positions)


@pytest.mark.parametrize("name", list(POLICIES))
def test_checkpoint_round_trip_and_modality_check(name, episodes, tmp_path):
    policy, config = build(name, "visuotactile", episodes)
    policy.eval()
    path = tmp_path / "policy.pt"
    save_policy(path, policy, {"note": "test"})
    loaded = load_policy(path, modality="visuotactile")  # torch.load(weights_only=True) inside
    batch = windows(episodes, [(0, 5)], config)
    torch.manual_seed(1)
    a = policy.predict_chunk(batch)
    torch.manual_seed(1)
    b = loaded.predict_chunk(batch)
    assert torch.allclose(a, b)
    with pytest.raises(ValueError, match="visuotactile .* cannot run as vision"):
        load_policy(path, modality="vision")
    # deployment settings change on the checkpoint (same weights, another way of acting); nothing else does
    settings = {"act": ["ensembling=oldest", "ensemble_k=0.01"],
                "diffusion": ["n_action_steps=2", "inference_steps=4", "sampler=ddim"]}[name]
    changed = load_policy(path, overrides=settings)
    assert [f"{k}={getattr(changed.config, k)}" for k in changed.config.DEPLOYMENT_FIELDS] == settings
    assert all(torch.equal(a, b) for a, b in zip(changed.state_dict().values(), loaded.state_dict().values()))
    assert checkpoint_config(path, settings) == (name, changed.config)  # the same, without building the model
    if name == "act":
        assert (changed.ensembler.k, changed.ensembler.order) == (0.01, "oldest")
    else:
        assert changed.chunks.execute == 2 and type(changed.sampler).__name__ == "DDIMScheduler"
    with pytest.raises(ValueError, match=f"horizon cannot change on a trained {name} policy"):
        load_policy(path, overrides=["horizon=5"])
    torch.save({"weights": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt is not a `vital train` policy checkpoint"):
        load_policy(tmp_path / "other.pt")
    (tmp_path / "cut.pt").write_bytes(path.read_bytes()[:4096])  # a copy cut short
    with pytest.raises(ValueError, match="policy checkpoint .*cut.pt cannot be read"):
        load_policy(tmp_path / "cut.pt")
    with pytest.raises(ValueError, match="policy checkpoint .*missing.pt does not exist"):
        load_policy(tmp_path / "missing.pt")


def test_random_shift_moves_each_image_in_training_and_none_at_evaluation(episodes):
    """Each shifted image is a window of the border-repeated image at its own offset, every offset
    in [-pad, pad] occurs; a policy shifts its cameras only in training mode."""
    image = torch.arange(25, dtype=torch.float32).view(1, 1, 5, 5).expand(64, 2, 5, 5)
    shifted = random_shift(image, 1, torch.Generator().manual_seed(0))
    padded = torch.nn.functional.pad(image[:1], (1, 1, 1, 1), mode="replicate")[0]
    windows_at = {(dy, dx): padded[:, dy:dy + 5, dx:dx + 5] for dy in range(3) for dx in range(3)}
    offsets = [next(o for o, window in windows_at.items() if torch.equal(window, s)) for s in shifted]
    assert set(offsets) == set(windows_at)
    assert torch.equal(random_shift(image, 0), image)

    torch.manual_seed(0)
    policy, config = build("act", "vision", episodes, ["random_shift=4"])
    plain = POLICIES["act"](dataclasses.replace(config, random_shift=0), policy.stats)
    plain.load_state_dict(policy.state_dict())
    batch = windows(episodes, [(0, 5), (1, 9)], config)
    policy.train()
    assert not torch.equal(policy.image_features(batch), policy.image_features(batch))
    policy.eval(), plain.eval()
    assert torch.equal(policy.image_features(batch), plain.image_features(batch))
    assert torch.equal(policy.predict_chunk(batch), plain.predict_chunk(batch))
    with pytest.raises(ValueError, match="random_shift must be >= 0"):
        make_config("act", "cpu", "vision", overrides=["random_shift=-1"])
    with pytest.raises(ValueError, match="random_shift moves camera images and cache_features"):
        make_config("act", "cpu", "vision", overrides=["random_shift=4", "cache_features=true"])


@pytest.mark.parametrize("name", list(POLICIES))
def test_state_dropout_hides_the_ee_position_in_training_only(name, episodes):
    """With state_dropout=1 a training-mode policy reads every sample's EE position as its mean and
    keeps the gripper width; in eval mode it reads the true state, as a policy without dropout does."""
    torch.manual_seed(0)
    policy, config = build(name, "vision", episodes, ["state_dropout=1.0"])
    plain = POLICIES[name](dataclasses.replace(config, state_dropout=0.0), policy.stats)
    plain.load_state_dict(policy.state_dict())
    batch = windows(episodes, [(0, 5), (1, 9), (2, 20)], config)
    policy.train()
    dropped = policy.state_inputs(batch)
    assert torch.equal(dropped[:, :3], torch.zeros(3, 3))
    assert torch.equal(dropped[:, 3], policy.norm.state(batch["state"])[:, 3])
    policy.eval(), plain.eval()
    assert torch.equal(policy.state_inputs(batch), plain.norm.state(batch["state"]))
    assert torch.equal(policy.state_inputs(batch), plain.state_inputs(batch))
    with pytest.raises(ValueError, match="state_dropout must be in"):
        make_config(name, "cpu", "vision", overrides=["state_dropout=1.5"])


def test_ensembling_weights_and_order_by_hand():
    horizon, k = 3, 0.25
    chunks = [np.full((horizon, 1), float(v)) for v in (1.0, 2.0, 4.0)]
    newest = TemporalEnsembler(horizon, k, "newest")
    oldest = TemporalEnsembler(horizon, k, "oldest")
    outs_new = [newest(c)[0] for c in chunks]
    outs_old = [oldest(c)[0] for c in chunks]
    w = [math.exp(-k * a) for a in (2, 1, 0)]  # ages of the chunks at step 2: 2, 1, 0
    assert outs_new[2] == pytest.approx((w[0] * 1 + w[1] * 2 + w[2] * 4) / sum(w))
    assert outs_old[2] == pytest.approx((1 * 1 + math.exp(-k) * 2 + math.exp(-2 * k) * 4) / sum(w))
    assert outs_new[2] > outs_old[2]  # the newest chunk weighs most in the authors' order
    assert outs_new[0] == outs_old[0] == 1.0
    # chunks older than the horizon drop out
    newest(np.full((horizon, 1), 8.0))
    assert len(newest.chunks) == horizon


def test_noise_schedule_is_diffusers_cosine_ddpm():
    config = make_config("diffusion", "paper", "vision")
    scheduler = make_scheduler(config)
    assert isinstance(scheduler, DDPMScheduler) and scheduler.config.num_train_timesteps == 100
    # squaredcos_cap_v2 by hand: alpha_bar(t) = cos((t / T + 0.008) / 1.008 * pi / 2)^2
    f = lambda t: math.cos((t / 100 + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    betas = [min(1 - f(i + 1) / f(i), 0.999) for i in range(100)]
    alpha_bar = np.cumprod(1 - np.array(betas))
    x, eps = torch.ones(1, 3, 4), torch.full((1, 3, 4), 0.5)
    for t in (0, 37, 99):
        expected = math.sqrt(alpha_bar[t]) * 1.0 + math.sqrt(1 - alpha_bar[t]) * 0.5
        noisy = scheduler.add_noise(x, eps, torch.tensor([t]))
        assert noisy[0, 0, 0].item() == pytest.approx(expected, rel=1e-5)
    scheduler.set_timesteps(config.inference_steps)
    assert len(scheduler.timesteps) == 10



def test_planning_ahead_in_the_background_acts_as_in_the_foreground(episodes):
    """policy_node's plan-ahead thread and `vital eval --plan-ahead` (foreground) drive the lab
    identically: a DP re-planning 2 ticks ahead, rolled out twice from the same seeds."""
    torch.manual_seed(0)
    policy, config = build("diffusion", "visuotactile", episodes)
    policy.for_inference()

    def rollout(background: bool) -> np.ndarray:
        policy.plan_ahead(2, background=background)
        torch.manual_seed(1)  # the denoising noise; the worker thread draws from the same generator
        goals = []
        with Lab(LabConfig(cameras=config.cameras, height=48, width=64)) as lab:
            obs = lab.reset("usb_plug", 0)
            policy.reset()
            for _ in range(3 * config.n_action_steps):
                goals.append(policy.select_action(obs))
                obs, _ = lab.step(goals[-1])
        policy.reset()
        return np.array(goals)

    foreground, background = rollout(False), rollout(True)
    np.testing.assert_array_equal(foreground, background)
    assert np.ptp(foreground[:, :3], axis=0).max() > 0  # the goals change: it is acting
    with pytest.raises(ValueError, match="temporal ensembling .* cannot plan ahead"):
        build("act", "vision", episodes)[0].plan_ahead(2)

# Diffusion Policy learns the denoising far more slowly than ACT its regression: after 1000 steps its
# sampled goals are still 7 cm off, after 2000 within 4.1 cm (with the wrist camera alone, 11 cm). To
# keep it short (three ResNet-18s' backward made it 0.7-1 s a step) it trains on cached features of its
# frozen random encoders, as `cache_features` cells do, and validates (so writes its checkpoints,
# weights and optimiser state) every 200 steps, not 25.
@pytest.mark.parametrize("name, steps, threshold, tolerance, extra", [
    ("act", 100, 0.5, 0.04, []),
    ("diffusion", 2000, 0.08, 0.05, ["cache_features=true", "val_every=200"])])
def test_overfits_one_demonstration_and_follows_it_in_the_lab(name, steps, threshold, tolerance, extra, small_bags,
                                                              tmp_path):
    """Loss (mean of the last val_every steps, 25 or 200; ACT: L1 + 10 KL, DP: noise MSE) falls below the threshold,
    and in the lab the first goals stay within ``tolerance`` m of the demonstrated ones and head
    the same way (a CI-sized training run learns the motion, not the millimetres; DP samples with
    its default DDPM sampler)."""
    # one demo to memorise: validation on none, cameras and tactile as in a visuotactile policy
    root = tmp_path / "one"
    demo = sorted((small_bags / "usb_plug").glob("episode_*"))[0]
    (root / "usb_plug").mkdir(parents=True)
    (root / "usb_plug" / demo.name).symlink_to(demo)
    config = make_config(name, "cpu", "visuotactile", overrides=TINY[name] + [
        f"steps={steps}", "val_every=25", "val_fraction=0", "lr=1e-3", "lr_backbone=1e-3", "batch_size=4"] + extra)
    metrics = train(name, root, config, tmp_path / "policy.pt", cache_dir=tmp_path / "cache", progress=False,
                    log=lambda *a: None)
    assert metrics["train_loss"] < threshold, metrics
    policy = load_policy(tmp_path / "policy.pt")
    episode = load_episodes(root, Preprocessing.of(config), tmp_path / "cache")[0]
    with Lab(LabConfig(height=48, width=64)) as lab:
        obs = lab.reset("usb_plug", int(episode.facts["seed"]))
        policy.reset()
        errors = []
        start = obs["ee_pos"].copy()
        for t in range(8):
            goal = policy.select_action(obs)
            errors.append(np.linalg.norm(goal[:3] - episode.goal[t, :3]))
            obs, _ = lab.step(goal)
    assert all(np.isfinite(errors))
    assert max(errors) < tolerance, errors
    moved, demonstrated = obs["ee_pos"] - start, episode.state[8, :3] - episode.state[0, :3]
    assert moved @ demonstrated / (np.linalg.norm(moved) * np.linalg.norm(demonstrated)) > 0.7


def test_resumed_training_ends_where_an_unbroken_run_does(small_bags, tmp_path):
    """ACT (its schedule is constant, so a run stopped at step 2 and carried on to 4 follows the same
    learning rates as one run to 4) with its sampled latent: weights and losses match to rounding,
    and a state saved under another configuration is refused."""
    def run(folder, steps, extra=()):
        config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + [
            f"steps={steps}", "val_every=2", "batch_size=2", "val_samples=4", *extra])
        return train("act", small_bags, config, tmp_path / folder / "policy.pt", cache_dir=tmp_path / "cache",
                     progress=False, log=lambda *a: None)

    straight = run("a", 4)
    run("b", 2)
    resumed = run("b", 4)
    assert resumed["val_loss"] == pytest.approx(straight["val_loss"], rel=1e-5)
    assert resumed["train_loss"] == pytest.approx(straight["train_loss"], rel=1e-5)
    a, b = (torch.load(tmp_path / f / "policy.pt.resume.pt", weights_only=True)["weights"] for f in "ab")
    for name, value in a.items():
        assert torch.allclose(value, b[name], atol=1e-6), name
    with pytest.raises(ValueError, match="another configuration"):
        run("b", 6, ["lr=3e-4"])


@pytest.mark.parametrize("name", list(POLICIES))
def test_training_step_profile_accounts_for_every_stage(name, small_bags, tmp_path):
    """`vital bench train`'s stages add up to the step and the encoders' share is found: their
    backward is zero only when no encoder trains (tactile-only with the frozen pretrained one)."""
    from vital.bench.training import bench_train
    from vital.models.pretraining.configuration_pretraining import make_config as pretrain_config
    from vital.training.pretrain import pretrain

    encoders = tmp_path / "encoders.pt"
    pretrain(small_bags, pretrain_config("cpu", ["steps=1", "val_fraction=0", "n_samples=3", "dt_min=2",
                                                  "episodes_per_step=1", "image_size=32x48", "tactile_size=32x48"]),
             encoders, cache_dir=tmp_path / "cache", progress=False, log=lambda *a: None)
    common = dict(steps=1, overrides=TINY[name] + ["batch_size=2"], cache_dir=tmp_path / "cache")
    trained = bench_train(small_bags, name, "cpu", "visuotactile", **common)
    frozen = bench_train(small_bags, name, "cpu", "tactile", encoders=str(encoders), **common)
    for result in (trained, frozen):
        assert set(result["stages_ms"]) == {"data", "encoders_forward", "head_forward", "encoders_backward",
                                            "head_backward", "optimiser"}
        assert all(v >= 0 for v in result["stages_ms"].values()), result["stages_ms"]
        # every mark in place: each stage between its marks takes time (stages_share is normalised, so
        # its sum says nothing)
        assert all(result["stages_ms"][k] > 0 for k in ("data", "head_forward", "head_backward", "optimiser")), \
            result["stages_ms"]
        assert result["peak_rss_mb"] > 100
    assert trained["stages_ms"]["encoders_forward"] > 0 and trained["stages_ms"]["encoders_backward"] > 0
    assert frozen["stages_ms"]["encoders_forward"] > 0 and frozen["stages_ms"]["encoders_backward"] == 0


def test_training_commands_keep_openmp_default_waits_unless_told(small_bags, tmp_path):
    """Training alone spins briefly between parallel regions (vital.train_alone); an OMP_WAIT_POLICY
    from the environment wins; other vital processes (nodes, evaluation workers) wait passively."""
    def run(*args, policy=None):
        env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
        env.update({"OMP_WAIT_POLICY": policy} if policy else {})
        return subprocess.run([sys.executable, *args], env=env, check=True, capture_output=True, text=True,
                              timeout=600).stdout

    bench = ["-m", "vital", "bench", "train", "act", "--bags", str(small_bags), "--steps", "1", "--json",
             "--cache", str(tmp_path / "cache"), *(arg for s in TINY["act"] for arg in ("--set", s))]
    assert json.loads(run(*bench))["omp_wait_policy"] == "default"
    assert json.loads(run(*bench, policy="PASSIVE"))["omp_wait_policy"] == "PASSIVE"
    assert run("-c", "import os, vital; print(os.environ['OMP_WAIT_POLICY'])").strip() == "PASSIVE"


def test_vital_processes_run_numpy_blas_on_one_thread_unless_told():
    """numpy's OpenBLAS is loaded with one thread in any process that imports vital first (nodes,
    evaluation workers, the CLI); an OPENBLAS_NUM_THREADS from the environment wins."""
    probe = ("import vital, numpy, threadpoolctl; print([i['num_threads'] for i in threadpoolctl.threadpool_info()"
             " if i['internal_api'] == 'openblas'])")

    def blas_threads(**extra):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"} | extra
        return json.loads(subprocess.run([sys.executable, "-c", probe], env=env, check=True, capture_output=True,
                                         text=True, timeout=120).stdout)

    assert blas_threads() == [1]
    assert blas_threads(OPENBLAS_NUM_THREADS="2") == [2]


@pytest.mark.parametrize("name", list(POLICIES))
def test_ddp_training_keeps_both_processes_in_step(name, small_bags, tmp_path):
    """`vital train` under torchrun, two gloo processes: each takes half of every batch and the
    gradients are averaged, so both end each step with the same weights. Same seeds and the same
    held-out windows then give both the same validation loss, which unsynchronised processes (each
    stepping on its own half, at a high learning rate) would not; rank 0's checkpoint loads."""
    sets = [arg for s in TINY[name] + ["threads=1", "batch_size=4", "lr=1e-2", "lr_backbone=1e-2", "val_every=2",
                                        "val_samples=4"] for arg in ("--set", s)]
    logs = tmp_path / "logs"
    subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                    f"--log-dir={logs}", "--redirects=3", "-m", "vital", "train", name, "--bags", str(small_bags),
                    "--modality", "visuotactile", "--encoders", "none", "--profile", "cpu", "--steps", "2",
                    "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "policy.pt"), *sets],
                   check=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, timeout=600)
    outputs = sorted(logs.glob("*/attempt_0/*/stdout.log"))
    reported = [re.findall(r"step 2: train loss \S+, val loss (\S+)", path.read_text()) for path in outputs]
    assert len(outputs) == 2 and all(len(r) == 1 for r in reported), reported
    assert reported[0] == reported[1]
    assert load_policy(tmp_path / "policy.pt", "visuotactile").name == name


@pytest.mark.parametrize("name", list(POLICIES))
def test_state_modality_reads_the_objects_trains_and_acts_in_the_lab(name, small_bags, tmp_path):
    """The privileged-state baseline: EE, gripper and the objects' poses (/sim/object_poses), no
    encoders. It trains from sim bags, its chunks depend on the objects, it rolls out in the lab, and
    an observation without the poses is a named error."""
    from vital.eval.evaluate import evaluate

    config = make_config(name, "cpu", "state", overrides=TINY[name] + ["steps=2", "val_every=2", "val_samples=4"])
    assert Preprocessing.of(config).objects
    metrics = train(name, small_bags, config, tmp_path / "state.pt", cache_dir=tmp_path / "cache", progress=False,
                    log=lambda *a: None)
    assert math.isfinite(metrics["val_loss"])
    policy = load_policy(tmp_path / "state.pt", "state")
    assert not policy.vision_encoders() and not hasattr(policy, "tactile_encoder")
    assert len(policy.stats["objects"]["mean"]) == 4 * 7  # usb_plug: plug, plug tip, target port, holder

    episode = load_episodes(small_bags, Preprocessing.of(config), tmp_path / "cache")[0]
    batch = windows([episode], [(0, 40)], config)
    moved = {**batch, "objects": batch["objects"] + 0.05}
    torch.manual_seed(0)
    chunk = policy.predict_chunk(batch)
    torch.manual_seed(0)
    assert not torch.allclose(chunk, policy.predict_chunk(moved))

    result = evaluate(tmp_path / "state.pt", "usb_plug", trials=1, workers=1, max_steps=5)
    assert result["trials"] == 1 and result["modality"] == "state"
    with pytest.raises(ValueError, match="needs the objects' poses"):
        policy.select_action({"ee_pos": np.zeros(3), "gripper_width": 0.04})


@pytest.mark.parametrize("name", list(POLICIES))
def test_state_modality_reads_each_objects_position_relative_to_the_ee(name, small_bags, tmp_path):
    """With relative_objects (the default) a policy's object inputs are each world pose plus the
    object's position minus the EE's, both normalised by the training set's statistics; without
    it the poses alone, and the network is sized for what it reads."""
    config = make_config(name, "cpu", "state", overrides=TINY[name])
    episodes = load_episodes(small_bags, Preprocessing.of(config), tmp_path / "cache")
    stats = policy_stats(episodes, config.horizon)
    relative = np.concatenate([(e.objects[..., :3] - e.state[:, None, :3]).reshape(len(e), -1) for e in episodes])
    assert np.allclose(stats["objects_relative"]["mean"], relative.mean(axis=0), atol=1e-5)
    assert np.allclose(stats["objects_relative"]["std"], relative.std(axis=0), rtol=1e-3)

    policy = POLICIES[name](config, stats)
    batch = windows(episodes, [(0, 30), (1, 5)], config)
    inputs = policy.object_inputs(batch)
    assert inputs.shape == (2, 4, 10)
    poses = batch["objects"].unflatten(-1, (-1, 7))
    by_hand = ((poses[..., :3] - batch["state"][:, None, :3]).flatten(1) - torch.tensor(stats["objects_relative"]["mean"])) \
        / torch.tensor(stats["objects_relative"]["std"])
    assert torch.allclose(inputs[..., 7:], by_hand.unflatten(-1, (-1, 3)), atol=1e-5)
    assert torch.allclose(inputs[..., :7], policy.norm.objects(batch["objects"]).unflatten(-1, (-1, 7)))
    # the EE moving (objects fixed) changes only the relative part
    moved = {**batch, "state": batch["state"] + torch.tensor([0.01, 0.0, 0.0, 0.0])}
    assert torch.equal(policy.object_inputs(moved)[..., :7], inputs[..., :7])
    assert not torch.allclose(policy.object_inputs(moved)[..., 7:], inputs[..., 7:])

    plain = POLICIES[name](dataclasses.replace(config, relative_objects=False), stats)
    assert plain.object_inputs(batch).shape == (2, 4, 7)
    assert plain.predict_chunk(batch).shape == policy.predict_chunk(batch).shape


def test_learning_rate_schedules_and_their_checks(small_bags, tmp_path):
    """lr_schedule=cosine warms up linearly and decays to 0 at the last step; constant holds lr. A cosine
    run is not carried on to another length (its decay was laid out over the first)."""
    rows = {}
    for schedule in ("constant", "cosine"):
        config = make_config("act", "cpu", "state", overrides=TINY["act"] + [
            f"lr_schedule={schedule}", "warmup_steps=2", "steps=8", "val_every=2", "val_samples=4", "lr=1e-3"])
        train("act", small_bags, config, tmp_path / f"{schedule}.pt", cache_dir=tmp_path / "cache", progress=False,
              log=lambda *a: None, tensorboard=False)
        lines = (tmp_path / f"{schedule}.log.csv").read_text().splitlines()[1:]
        rows[schedule] = [float(line.split(",")[3]) for line in lines]
    assert rows["constant"] == [1e-3] * 4
    assert rows["cosine"][0] == pytest.approx(1e-3) and rows["cosine"][-1] == pytest.approx(0.0, abs=1e-9)
    assert rows["cosine"] == sorted(rows["cosine"], reverse=True)
    longer = make_config("act", "cpu", "state", overrides=TINY["act"] + [
        "lr_schedule=cosine", "warmup_steps=2", "steps=12", "val_every=2", "val_samples=4", "lr=1e-3"])
    with pytest.raises(ValueError, match="made for steps=8 and its cosine learning-rate schedule"):
        train("act", small_bags, longer, tmp_path / "cosine.pt", cache_dir=tmp_path / "cache", progress=False,
              log=lambda *a: None, tensorboard=False)
    for bad, match in (("lr_schedule=linear", "lr_schedule must be one of"), ("ema_decay=1", "ema_decay must be in"),
                       ("warmup_steps=-1", "warmup_steps must be >= 0")):
        with pytest.raises(ValueError, match=match):
            make_config("act", "cpu", "state", overrides=[bad])


def test_weight_ema_averages_the_trainable_weights_and_copies_the_rest():
    """After each update every trainable weight's average moves (1 - decay) of the way to it; frozen
    weights stay the policy's and buffers follow it; a state of torch's AveragedModel loads."""
    from torch import nn

    from vital.training.ema import WeightEMA

    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4), nn.Linear(4, 2))
    model[0].requires_grad_(False)
    ema = WeightEMA(model, 0.9)
    expected = model[2].weight.detach().clone()
    for _ in range(3):
        with torch.no_grad():
            for p in model.parameters():
                if p.requires_grad:
                    p.add_(1.0)
            model[1].running_mean.add_(0.5)
        expected = 0.9 * expected + 0.1 * model[2].weight.detach()
        ema.update()
    torch.testing.assert_close(ema.module[2].weight, expected)
    assert not torch.allclose(ema.module[2].weight, model[2].weight)
    torch.testing.assert_close(ema.module[1].running_mean, model[1].running_mean)
    torch.testing.assert_close(ema.module[0].weight, model[0].weight)  # frozen: never trained, never averaged
    assert not any(p.requires_grad for p in ema.module.parameters())
    old = torch.optim.swa_utils.AveragedModel(model)
    ema.load_state_dict(old.state_dict())
    torch.testing.assert_close(ema.module[2].weight, model[2].weight)
    with pytest.raises(ValueError, match="ema_decay must be in"):
        WeightEMA(model, 1.0)
