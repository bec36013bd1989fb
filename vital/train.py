"""`vital train act|diffusion`: one training loop for every policy.

    vital train act --bags bags/usb_plug --modality visuotactile --encoders runs/encoders.pt \
        --profile cpu --out runs/act_vt.pt

Samples are (episode, t) windows: the observation at t and the goal chunk t .. t + horizon - 1
(padded with the last goal past the episode's end). Validation loss on held-out episodes every
``val_every`` steps; the best checkpoint is kept in ``--out`` (config, statistics and weights,
loadable with torch.load(weights_only=True)), the latest state in ``<out>.resume.pt`` (resume by
running the same command again), and a CSV log beside them. Runs under torchrun with DDP.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from diffusers.optimization import get_constant_schedule_with_warmup, get_cosine_schedule_with_warmup
from tqdm import tqdm

from .config import from_json, load_resume_state, load_saved, to_json, with_overrides
from .dataset import Episode, Preprocessing, load_episodes, normalisation_stats, split_episodes
from .policies import PROFILES, Policy, policy_class
from .pretrain import Distributed


def make_config(policy: str, profile: str, modality: str, encoders: str | None = None,
                overrides: list[str] | None = None):
    profiles = PROFILES[policy_class(policy).name]
    if profile not in profiles:
        raise ValueError(f"unknown profile {profile!r}; valid profiles: {', '.join(profiles)}")
    config = dataclasses.replace(profiles[profile], modality=modality,
                                 encoders=None if encoders in (None, "none") else str(encoders))
    return with_overrides(config, overrides)


def policy_stats(episodes: list[Episode], horizon: int, seed: int = 0) -> dict:
    """Dataset statistics plus what the policies' action encodings need: goal min / max (DP) and
    mean / std of goal chunks relative to the current EE position (ACT)."""
    stats = normalisation_stats(episodes, seed=seed)
    goals = np.concatenate([e.goal for e in episodes])
    stats["goal"].update(min=goals.min(axis=0).tolist(), max=goals.max(axis=0).tolist())
    relative = []
    for e in episodes:
        for k in range(horizon):
            rel = e.goal[np.minimum(np.arange(len(e)) + k, len(e) - 1)].copy()
            rel[:, :3] -= e.state[:, :3]
            relative.append(rel)
    relative = np.concatenate(relative)
    stats["relative"] = {"mean": relative.mean(axis=0).tolist(),
                         "std": np.maximum(relative.std(axis=0), 1e-3).tolist()}
    return stats


def windows(episodes: list[Episode], picks: list[tuple[int, int]], config) -> dict:
    """The batch of (episode index, timestep) picks as raw float tensors."""
    h = config.horizon
    batch = {"state": [], "action": [], "action_is_pad": []}
    if config.uses_vision:
        batch["images"] = []
    if config.uses_tactile:
        batch["tactile"] = []
    for e, t in picks:
        ep = episodes[e]
        span = np.arange(t, t + h)
        batch["state"].append(ep.state[t])
        batch["action"].append(ep.goal[np.minimum(span, len(ep) - 1)])
        batch["action_is_pad"].append(span >= len(ep))
        if config.uses_vision:
            batch["images"].append(ep.images[t])
        if config.uses_tactile:
            batch["tactile"].append(ep.tactile[t])
    out = {k: torch.from_numpy(np.stack(v)) for k, v in batch.items()}
    out["state"], out["action"] = out["state"].float(), out["action"].float()
    if config.uses_vision:
        out["images"] = out["images"].float().div_(255.0).permute(0, 1, 4, 2, 3)
    if config.uses_tactile:
        out["tactile"] = out["tactile"].float().permute(0, 3, 1, 2)
    return out


def random_picks(episodes: list[Episode], count: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    lengths = np.array([len(e) for e in episodes])
    flat = rng.integers(0, lengths.sum(), count)
    starts = np.cumsum(lengths) - lengths
    ep = np.searchsorted(starts, flat, side="right") - 1
    return [(int(e), int(f - starts[e])) for e, f in zip(ep, flat)]


# --- checkpoints ---------------------------------------------------------------------------------

def save_policy(path: Path, policy: Policy, metrics: dict) -> None:
    torch.save({"kind": "vital_policy", "policy": policy.name, "config": to_json(policy.config),
                "stats": json.dumps(policy.stats), "metrics": json.dumps(metrics),
                "weights": policy.state_dict()}, path)


def load_policy(path: Path, modality: str | None = None) -> Policy:
    """A trained policy, ready for inference (`Policy.for_inference`). ``modality``, when given, must match the checkpoint's."""
    blob = load_saved(path, "vital_policy", "policy checkpoint", "vital train")
    cls = policy_class(blob["policy"])
    config = from_json(cls.config_class, blob["config"])
    if modality is not None and modality != config.modality:
        raise ValueError(f"{path} is a {config.modality} {cls.name} policy; it cannot run as {modality}")
    policy = cls(config, json.loads(blob["stats"]))
    policy.load_state_dict(blob["weights"])
    policy.metrics = json.loads(blob["metrics"])
    return policy.for_inference()


# --- the loop ------------------------------------------------------------------------------------

@torch.no_grad()
def validate(policy: Policy, episodes: list[Episode], picks, config, chunk: int = 16) -> float:
    was_training = policy.training
    policy.eval()
    with torch.random.fork_rng():
        torch.manual_seed(config.seed)  # the same noise every pass: diffusion losses are comparable
        losses = [policy(windows(episodes, picks[k:k + chunk], config))[0].item() * len(picks[k:k + chunk])
                  for k in range(0, len(picks), chunk)]
    policy.train(was_training)
    return sum(losses) / len(picks)


def setup(policy_name: str, bags: Path, config, cache_dir: Path | None = None):
    """(policy, optimiser, train episodes, validation episodes) of a fresh training run."""
    episodes = load_episodes(bags, Preprocessing.of(config), cache_dir)
    train_eps, val_eps = split_episodes(episodes, config.val_fraction, config.split_seed)
    torch.manual_seed(config.seed)
    policy = policy_class(policy_name)(config, policy_stats(train_eps, config.horizon, config.seed))
    if config.encoders:
        policy.load_pretrained(config.encoders)
    # fused: on a CPU, AdamW's default loop over tensors takes nearly as long as the backward pass
    optimiser = torch.optim.AdamW(policy.optim_groups(), weight_decay=config.weight_decay, fused=True)
    return policy, optimiser, train_eps, val_eps


def optimiser_step(policy: Policy, optimiser, loss: torch.Tensor) -> None:
    optimiser.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
    optimiser.step()


def train(policy_name: str, bags: Path, config, out: Path, cache_dir: Path | None = None,
          progress: bool = True, log=print) -> dict:
    """Train (or resume) a policy; returns its metrics (also stored in the checkpoint)."""
    cls = policy_class(policy_name)
    dist = Distributed.start_run(config, "batch_size", out)
    out = Path(out)
    policy, optimiser, train_eps, val_eps = setup(policy_name, bags, config, cache_dir)
    log(f"training {cls.name} ({config.modality}, encoders: {config.encoders or 'random'}) on "
        f"{len(train_eps)} demonstrations, validating on {len(val_eps)}")
    warmup = getattr(config, "warmup_steps", 0)
    schedule = (get_cosine_schedule_with_warmup(optimiser, warmup, config.steps) if cls.name == "diffusion"
                else get_constant_schedule_with_warmup(optimiser, warmup))
    ema = None
    if getattr(config, "ema_decay", 0.0) > 0:
        ema = torch.optim.swa_utils.AveragedModel(policy, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(config.ema_decay))
    val_picks = random_picks(val_eps, config.val_samples, np.random.default_rng([config.seed, 10**9])) if val_eps else []

    resume_path = out.with_name(out.name + ".resume.pt")
    log_path = out.with_suffix(".log.csv")
    start, best, metrics = 0, float("inf"), {}
    state = load_resume_state(resume_path, config)
    if state is not None:
        policy.load_state_dict(state["weights"])
        optimiser.load_state_dict(state["optimiser"])
        schedule.load_state_dict(state["schedule"])
        if ema is not None:
            ema.load_state_dict(state["ema"])
        if "torch_rng" in state:  # states saved before it was kept resume with a fresh stream
            torch.set_rng_state(state["torch_rng"])
        start, best, metrics = int(state["step"]), float(state["best"]), json.loads(state["metrics"])
        log(f"resuming from step {start}")
    elif dist.rank == 0:
        log_path.write_text("step,train_loss,val_loss,lr,seconds\n")
    wrapped = torch.nn.parallel.DistributedDataParallel(policy) if dist.active else policy

    def evaluated_model() -> Policy:
        return ema.module if ema is not None else policy

    def save_resume(step: int) -> None:
        if dist.rank == 0:
            state = {"config": to_json(config), "weights": policy.state_dict(), "optimiser": optimiser.state_dict(),
                     "schedule": schedule.state_dict(), "step": step, "best": best, "metrics": json.dumps(metrics),
                     "torch_rng": torch.get_rng_state()}  # ACT's latent and DP's noise draws go on as unbroken
            if ema is not None:
                state["ema"] = ema.state_dict()
            tmp = resume_path.with_name(resume_path.name + ".tmp")
            torch.save(state, tmp)
            tmp.replace(resume_path)

    bar = tqdm(range(start, config.steps), initial=start, total=config.steps, desc=f"train {cls.name}",
               disable=not progress or dist.rank != 0)
    started, losses = time.perf_counter(), []
    for step in bar:
        rng = np.random.default_rng([config.seed, step])
        picks = random_picks(train_eps, config.batch_size, rng)[dist.rank::dist.world]
        loss, info = wrapped(windows(train_eps, picks, config))
        optimiser_step(policy, optimiser, loss)
        schedule.step()
        if ema is not None:
            ema.update_parameters(policy)
        losses.append(dist.mean(loss.item()))
        if step == 0:
            metrics["first_step_loss"] = losses[-1]
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        done = step + 1
        if done % config.val_every == 0 or done == config.steps:
            val_loss = validate(evaluated_model(), val_eps, val_picks, config) if val_eps else float("nan")
            train_loss = float(np.mean(losses[-config.val_every:]))
            if dist.rank == 0:
                with open(log_path, "a", newline="") as f:
                    csv.writer(f).writerow([done, f"{train_loss:.6f}", f"{val_loss:.6f}",
                                            f"{schedule.get_last_lr()[0]:.3g}", f"{time.perf_counter() - started:.1f}"])
            bar.write(f"step {done}: train loss {train_loss:.4f}, val loss {val_loss:.4f}")
            metrics.update(last_step=done, train_loss=train_loss, val_loss=val_loss)
            if not val_eps or val_loss < best:
                best = val_loss
                metrics.update(best_step=done, best_val_loss=val_loss)
                if dist.rank == 0:
                    save_policy(out, evaluated_model(), metrics)
            save_resume(done)
    if config.steps > start:
        metrics["samples_per_second"] = config.batch_size * (config.steps - start) / (time.perf_counter() - started)
        if dist.rank == 0:
            save_resume(config.steps)
    if dist.active:
        torch.distributed.destroy_process_group()
    return metrics
