"""`vital train act|diffusion`: one training loop for every policy.

    vital train act --bags bags/usb_plug --modality visuotactile --encoders runs/encoders.pt \
        --profile cpu --out runs/act_vt.pt

Samples are (episode, t) windows: the observation at t and the goal chunk t .. t + horizon - 1
(padded with the last goal past the episode's end); the batch of step s is drawn from (seed, s), built
by a DataLoader (`vital.training.loader`). Validation loss on held-out episodes every ``val_every`` steps.
The best checkpoint is kept in ``--out`` (config, statistics and CPU weights, loadable with
torch.load(weights_only=True) on any machine): by default the lowest validation loss; with rollout
checks (``--eval-every N --eval-trials K``, `vital.eval.curves`) the highest rollout success in the lab,
ties going to the later step (``--keep best``), or the last step's weights (``--keep last``), with
the curve in ``<out>.curve.csv`` / ``.png``. The latest state
is in ``<out>.resume.pt`` (resume by running the same command again); a CSV log and TensorBoard
event files (``<out>.tb/``) go beside them. Runs on ``--device`` (CUDA with bf16 / fp16 autocast,
or the CPU in fp32) and under torchrun with DDP.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from diffusers.optimization import get_constant_schedule_with_warmup, get_cosine_schedule_with_warmup
from tqdm import tqdm

from ..data.dataset import (Episode, Preprocessing, channel_stats, load_episodes, normalisation_stats, split_episodes,
                            trim_idle_start)
from ..data.feature_cache import attach_features, feature_stats
from ..io import bags as bag_files
from ..io.files import writable_folder
from ..models.config import (contents_of, from_json, load_resume_state, load_saved, save_atomically, to_json,
                             with_overrides)
from ..models.policies import PROFILES, Policy, PolicyConfig, policy_class
from .device import autocast, cpu_state_dict, grad_scaler, resolve_device, to_device
from .distributed import Distributed
from .ema import WeightEMA
from .loader import step_loader
from .run_files import curve_paths, log_paths, resume_path, snapshot_path


def make_config(policy: str, profile: str, modality: str, encoders: str | None = None,
                overrides: list[str] | None = None):
    profiles = PROFILES[policy_class(policy).name]
    if profile not in profiles:
        raise ValueError(f"unknown profile {profile!r}; valid profiles: {', '.join(profiles)}")
    config = dataclasses.replace(profiles[profile], modality=modality,
                                 encoders=None if encoders in (None, "none") else str(encoders))
    return with_overrides(config, overrides)


def policy_stats(episodes: list[Episode], horizon: int, seed: int = 0) -> dict:
    """Dataset statistics plus what the policies' action encodings need: goal min / max (DP's world
    frame) and mean / std (ACT) and min / max (DP) of goal chunks relative to the current EE position."""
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
                         "std": np.maximum(relative.std(axis=0), 1e-3).tolist(),
                         "min": relative.min(axis=0).tolist(), "max": relative.max(axis=0).tolist()}
    if "objects" in stats:  # the objects' positions relative to the EE (`Policy.object_inputs`)
        stats["objects_relative"] = channel_stats(
            [(e.objects[..., :3] - e.state[:, None, :3]).reshape(len(e), -1) for e in episodes])
    return stats


def uses_cached_features(config) -> bool:
    """Whether training reads cached encoder features (`vital.data.feature_cache`) instead of images."""
    return bool(getattr(config, "cache_features", False)) and (config.uses_vision or config.uses_tactile)


def windows(episodes: list[Episode], picks: list[tuple[int, int]], config) -> dict:
    """The batch of (episode index, timestep) picks as raw float tensors; with cached features
    (`uses_cached_features`) the encoders' maps ("image_features", "tactile_features") stand in
    for the images and tactile maps."""
    cached = uses_cached_features(config)
    images, tactile = config.uses_vision and not cached, config.uses_tactile and not cached
    h = config.horizon
    batch = {"state": [], "action": [], "action_is_pad": []}
    if images:
        batch["images"] = []
    if tactile:
        batch["tactile"] = []
    if config.objects:
        batch["objects"] = []
    for e, t in picks:
        ep = episodes[e]
        span = np.arange(t, t + h)
        batch["state"].append(ep.state[t])
        batch["action"].append(ep.goal[np.minimum(span, len(ep) - 1)])
        batch["action_is_pad"].append(span >= len(ep))
        if images:
            batch["images"].append(ep.images[t])
        if tactile:
            batch["tactile"].append(ep.tactile[t])
        if config.objects:
            batch["objects"].append(ep.objects[t].reshape(-1))
    out = {k: torch.from_numpy(np.stack(v)) for k, v in batch.items()}
    out["state"], out["action"] = out["state"].float(), out["action"].float()
    if images:
        out["images"] = out["images"].float().div_(255.0).permute(0, 1, 4, 2, 3)
    if tactile:
        out["tactile"] = out["tactile"].float().permute(0, 3, 1, 2)
    if config.objects:
        out["objects"] = out["objects"].float()
    if cached:
        for name, used in (("image_features", config.uses_vision), ("tactile_features", config.uses_tactile)):
            if not used:
                continue
            if any(episodes[e].features is None or name not in episodes[e].features for e, _ in picks):
                raise ValueError(f"cache_features is set but an episode carries no {name}: load the episodes "
                                 "through vital.training.train.setup (vital.data.feature_cache.attach_features)")
            out[name] = torch.from_numpy(np.stack([episodes[e].features[name][t] for e, t in picks]))
    return out


def random_picks(episodes: list[Episode], count: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    lengths = np.array([len(e) for e in episodes])
    flat = rng.integers(0, lengths.sum(), count)
    starts = np.cumsum(lengths) - lengths
    ep = np.searchsorted(starts, flat, side="right") - 1
    return [(int(e), int(f - starts[e])) for e, f in zip(ep, flat)]


# --- checkpoints ---------------------------------------------------------------------------------

def save_policy(path: Path, policy: Policy, metrics: dict) -> None:
    """A policy checkpoint with CPU tensors, whatever device trained it."""
    save_atomically({"kind": "vital_policy", "policy": policy.name, "config": to_json(policy.config),
                     "stats": json.dumps(policy.stats), "metrics": json.dumps(metrics),
                     "weights": cpu_state_dict(policy)}, path)


def load_policy(path: Path, modality: str | None = None, device: str | torch.device = "cpu",
                overrides: list[str] | tuple[str, ...] = ()) -> Policy:
    """A trained policy on ``device``, ready for inference (`Policy.for_inference`). ``modality``,
    when given, must match the checkpoint's. ``overrides`` (``key=value``) change its deployment
    settings, the config's ``DEPLOYMENT_FIELDS`` (ACT's ensembling, DP's re-planning and sampler)."""
    blob = load_saved(path, "vital_policy", "policy checkpoint", "vital train")
    with contents_of(path, "policy checkpoint"):
        cls, config = _deployed_config(blob, overrides)
        if modality is not None and modality != config.modality:
            raise ValueError(f"{path} is a {config.modality} {cls.name} policy; it cannot run as {modality}")
        policy = cls(config, json.loads(blob["stats"]))
        policy.load_state_dict(blob["weights"])
        policy.metrics = json.loads(blob["metrics"])
    return policy.to(resolve_device(device)).for_inference()


def checkpoint_config(path: Path, overrides: list[str] | tuple[str, ...] = ()) -> tuple[str, PolicyConfig]:
    """The policy kind ("act", "diffusion") and config a checkpoint would run with under
    ``overrides``, as `load_policy` checks them, without building the model."""
    blob = load_saved(path, "vital_policy", "policy checkpoint", "vital train")
    with contents_of(path, "policy checkpoint"):
        cls, config = _deployed_config(blob, overrides)
    return cls.name, config


def _deployed_config(blob: dict, overrides) -> tuple[type[Policy], PolicyConfig]:
    cls = policy_class(blob["policy"])
    config = with_overrides(from_json(cls.config_class, blob["config"]), overrides,
                            allowed=cls.config_class.DEPLOYMENT_FIELDS,
                            refusal=f"cannot change on a trained {cls.name} policy: it shaped what the policy learnt")
    return cls, config


def recorded_task(bags: Path) -> str:
    """The task the finished episode bags under ``bags`` were recorded for, from their metadata alone
    (nothing decoded); a ValueError if there are none or they disagree."""
    facts = [bag_files.read_metadata(path).get("custom_data", {}) for path in bag_files.scan(Path(bags))["finished"]]
    if not facts:
        raise ValueError(f"no usable episode bags under {bags}")
    tasks = sorted({str(f.get("task")) for f in facts if f.get("task")})
    if len(tasks) != 1:
        raise ValueError(f"the demonstrations name {'no task' if not tasks else 'tasks ' + ', '.join(tasks)}: "
                         "give the task to roll out in (--eval-task)")
    return tasks[0]


# --- the loop ------------------------------------------------------------------------------------

@torch.no_grad()
def validate(policy: Policy, episodes: list[Episode], picks, config, chunk: int = 16,
             device: torch.device = torch.device("cpu")) -> float:
    was_training = policy.training
    policy.eval()
    devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(config.seed)  # the same noise every pass: diffusion losses are comparable
        losses = []
        for k in range(0, len(picks), chunk):
            part = picks[k:k + chunk]
            with autocast(device):
                losses.append(policy(to_device(windows(episodes, part, config), device))[0].item() * len(part))
    policy.train(was_training)
    return sum(losses) / len(picks)


def setup(policy_name: str, bags: Path, config, cache_dir: Path | None = None,
          device: torch.device = torch.device("cpu"), progress: bool = False, log=print):
    """(policy on ``device``, optimiser, train episodes, validation episodes) of a fresh training run;
    with ``config.cache_features`` the episodes carry their frozen encoders' features."""
    episodes = load_episodes(bags, Preprocessing.of(config), cache_dir)
    if config.idle_frames >= 0:
        episodes = [trim_idle_start(e, config.idle_frames) for e in episodes]
    train_eps, val_eps = split_episodes(episodes, config.val_fraction, config.split_seed)
    torch.manual_seed(config.seed)
    policy = policy_class(policy_name)(config, policy_stats(train_eps, config.horizon, config.seed))
    if config.encoders:
        policy.load_pretrained(config.encoders)
    policy.freeze_encoders()
    policy.to(device)
    if uses_cached_features(config):
        attach_features(policy, train_eps + val_eps, cache_dir, progress=progress, log=log)
        if config.standardize_features:
            policy.set_feature_stats(feature_stats(train_eps))
    # fused: on a CPU, AdamW's default loop over tensors takes nearly as long as the backward pass
    optimiser = torch.optim.AdamW(policy.optim_groups(), weight_decay=config.weight_decay, fused=True)
    return policy, optimiser, train_eps, val_eps


def train_batch(episodes: list[Episode], config, step: int, rank: int = 0, world: int = 1) -> dict:
    """The batch of optimisation step ``step`` (this rank's share of it), from (seed, step) alone."""
    picks = random_picks(episodes, config.batch_size, np.random.default_rng([config.seed, step]))
    return windows(episodes, picks[rank::world], config)


def train_step(model, policy: Policy, optimiser, scaler, batch: dict, device: torch.device):
    """One optimisation step: forward (``model``: the policy or its DDP wrapper) under autocast,
    scaled backward, gradient clipping at norm 10, the optimiser's step. Returns (loss, info)."""
    with autocast(device):
        loss, info = model(to_device(batch, device))
    optimiser.zero_grad(set_to_none=True)
    scaler.scale(loss).backward()
    scaler.unscale_(optimiser)
    torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
    scaler.step(optimiser)
    scaler.update()
    return loss, info


class TrainingLog:
    """The CSV log (one row per validation) and TensorBoard event files beside the checkpoint."""

    COLUMNS = "step,train_loss,val_loss,lr,seconds\n"

    def __init__(self, out: Path, resumed_at: int, enabled: bool, tensorboard: bool = True) -> None:
        self.csv, board = log_paths(out)
        self.enabled = enabled
        self.board = None
        if not enabled:
            return
        if not resumed_at or not self.csv.is_file():
            self.csv.write_text(self.COLUMNS)
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # purge_step: a resumed run overwrites what the interrupted one logged after its last save
            self.board = SummaryWriter(str(board), purge_step=resumed_at or None)

    def scalars(self, step: int, values: dict[str, float]) -> None:
        if self.board is not None:
            for key, value in values.items():
                if value is not None and math.isfinite(value):
                    self.board.add_scalar(key, value, step)

    def row(self, step: int, train_loss: float, val_loss: float, lr: float, seconds: float) -> None:
        if self.enabled:
            with open(self.csv, "a", newline="") as f:
                csv.writer(f).writerow([step, f"{train_loss:.6f}", f"{val_loss:.6f}", f"{lr:.3g}", f"{seconds:.1f}"])

    def close(self) -> None:
        if self.board is not None:
            self.board.close()


def train(policy_name: str, bags: Path, config, out: Path, cache_dir: Path | None = None,
          progress: bool = True, log=print, device: str | torch.device = "auto", rollouts=None,
          loader_workers: int | None = None, tensorboard: bool = True, keep_snapshots: bool = False) -> dict:
    """Train (or resume) a policy; returns its metrics (also stored in the checkpoint).

    ``device``: auto|cpu|cuda|cuda:N. ``rollouts``: a `vital.eval.curves.RolloutCheck`; with it the
    kept checkpoint is the one its rule (``keep``) chooses on the curve: the highest rollout success,
    or the last step's. ``loader_workers``: DataLoader
    worker processes (None: `vital.training.loader.default_workers`). ``keep_snapshots``: keep every rolled-out
    snapshot (<out stem>.stepNNNNNNN.pt) rather than only the best, for `vital curve --run`."""
    cls = policy_class(policy_name)
    writable_folder(Path(out).parent, "the checkpoint's folder")  # before the hours of training that end there
    dist = Distributed.start_run(config, "batch_size", out, device)
    device, out, main = dist.device, Path(out), dist.rank == 0
    policy, optimiser, train_eps, val_eps = setup(policy_name, bags, config, cache_dir, device, progress=progress and main,
                                                   log=log)
    log(f"training {cls.name} ({config.modality}, encoders: {config.encoders or 'random'}) on "
        f"{len(train_eps)} demonstrations, validating on {len(val_eps)}, on {device}"
        + (f" with DDP x {dist.world}" if dist.active else ""))
    schedule = (get_cosine_schedule_with_warmup(optimiser, config.warmup_steps, config.steps)
                if config.lr_schedule == "cosine" else get_constant_schedule_with_warmup(optimiser, config.warmup_steps))
    scaler = grad_scaler(device)
    ema = None
    if config.ema_decay > 0:
        ema = WeightEMA(policy, config.ema_decay)
    val_picks = random_picks(val_eps, config.val_samples, np.random.default_rng([config.seed, 10**9])) if val_eps else []

    resume_at = resume_path(out)
    start, best, metrics = 0, float("inf"), {}
    state = load_resume_state(resume_at, config)
    if state is not None:
        with contents_of(resume_at, "resume state"):
            policy.load_state_dict(state["weights"])
            optimiser.load_state_dict(state["optimiser"])
            schedule.load_state_dict(state["schedule"])
            if "scaler" in state:
                scaler.load_state_dict(state["scaler"])
            if ema is not None:
                ema.load_state_dict(state["ema"])
            if "torch_rng" in state:  # states saved before it was kept resume with a fresh stream
                torch.set_rng_state(state["torch_rng"])
        if "cuda_rng" in state and device.type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng"], device)
        start, best, metrics = int(state["step"]), float(state["best"]), json.loads(state["metrics"])
        log(f"resuming from step {start}")
    training_log = TrainingLog(out, start, enabled=main, tensorboard=tensorboard)
    curve = curve_paths(out)[0]
    if rollouts is not None and main and not start:
        curve.unlink(missing_ok=True)  # a fresh run starts a fresh curve
    wrapped = dist.wrap(policy)

    def evaluated_model() -> Policy:
        return ema.module if ema is not None else policy

    def save_resume(step: int) -> None:
        if main:
            state = {"config": to_json(config), "weights": cpu_state_dict(policy), "optimiser": optimiser.state_dict(),
                     "schedule": schedule.state_dict(), "scaler": scaler.state_dict(), "step": step, "best": best,
                     "metrics": json.dumps(metrics),
                     "torch_rng": torch.get_rng_state()}  # ACT's latent and DP's noise draws go on as unbroken
            if device.type == "cuda":
                state["cuda_rng"] = torch.cuda.get_rng_state(device)
            if ema is not None:
                state["ema"] = cpu_state_dict(ema)
            save_atomically(state, resume_at)

    def check_rollouts(step: int, val_loss: float) -> None:
        """Roll the current model out (`vital.eval.curves`); keep it as ``out`` if the check's rule
        (``rollouts.keep``: the best so far, or the last) keeps this step."""
        if main:
            snapshot = snapshot_path(out, step)
            save_policy(snapshot, evaluated_model(), {**metrics, "last_step": step, "val_loss": val_loss})
            point, chosen = rollouts.record(out, snapshot, step, val_loss, device=str(device),
                                           title=f"{cls.name} {config.modality} ({out.stem})", log=bar.write)
            training_log.scalars(step, {"rollout/success_rate": point.success_rate})
            metrics.update(rollout_success_rate=point.success_rate, curve=str(curve))
            if chosen.step == step:  # kept by the rule: ``out`` gets it, with the metrics that say so
                metrics.update(best_step=step, best_success_rate=point.success_rate, best_val_loss=val_loss)
                kept = out.with_name(out.name + ".tmp")
                save_policy(kept, evaluated_model(), {**metrics, "last_step": step, "val_loss": val_loss})
                kept.replace(out)
            if not keep_snapshots:
                snapshot.unlink()
        if dist.active:
            torch.distributed.barrier()

    steps = range(start, config.steps)
    batches = step_loader(lambda step: train_batch(train_eps, config, step, dist.rank, dist.world), steps, device,
                          loader_workers)
    bar = tqdm(steps, initial=start, total=config.steps, desc=f"train {cls.name}", disable=not progress or not main)
    started, losses, val_loss = time.perf_counter(), [], float("nan")
    for step, batch in zip(bar, batches):
        loss, info = train_step(wrapped, policy, optimiser, scaler, batch, device)
        schedule.step()
        if ema is not None:
            ema.update()
        losses.append(dist.mean(loss.item()))
        if step == 0:
            metrics["first_step_loss"] = losses[-1]
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        done = step + 1
        validating = done % config.val_every == 0 or done == config.steps
        rolling_out = rollouts is not None and (done % rollouts.every == 0 or done == config.steps)
        if done % 10 == 0 or validating or rolling_out:
            rate = config.batch_size * (done - start) / (time.perf_counter() - started)
            training_log.scalars(done, {"train/loss": losses[-1], **{f"train/{k}": v for k, v in info.items()},
                                        "train/lr": schedule.get_last_lr()[0], "train/samples_per_second": rate})
        if validating or rolling_out:
            val_loss = validate(evaluated_model(), val_eps, val_picks, config, device=device) if val_eps else float("nan")
            training_log.scalars(done, {"val/loss": val_loss})
        if validating:
            train_loss = float(np.mean(losses[-config.val_every:]))
            training_log.row(done, train_loss, val_loss, schedule.get_last_lr()[0], time.perf_counter() - started)
            bar.write(f"step {done}: train loss {train_loss:.4f}, val loss {val_loss:.4f}")
            metrics.update(last_step=done, train_loss=train_loss, val_loss=val_loss)
            if rollouts is None and (not val_eps or val_loss < best):
                best = val_loss
                metrics.update(best_step=done, best_val_loss=val_loss)
                if main:
                    save_policy(out, evaluated_model(), metrics)
        if rolling_out:
            check_rollouts(done, val_loss)
        if validating or rolling_out:
            save_resume(done)
    if config.steps > start:
        metrics["samples_per_second"] = config.batch_size * (config.steps - start) / (time.perf_counter() - started)
        save_resume(config.steps)
    training_log.close()
    dist.close()
    return metrics
