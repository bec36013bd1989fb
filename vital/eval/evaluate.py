"""`vital eval`: a trained policy's success rate in the lab, as the paper evaluates it.

Each trial is a seeded rollout: reset the lab (task, seed, gel pad), then the policy's goal plus
Gaussian noise (paper: std 2.5 mm on the position) every 10 Hz step until success, an
unrecoverable state or the step limit (300). Reported: success rate with a Wilson 95% interval,
failure reasons, how many trials reached each of the task's milestones (e.g. plug lifted, at the
port), mean episode length and the force metric (per trial the mean absolute tangential
strain per step, |(strain_x, strain_y)| averaged over the GelSight map; the median over trials).
Camera frames pass through the recorder's JPEG first, as in the training data and on the ROS path.
Trials run in worker processes; the same seeds give the same numbers. Chosen trials can also be
filmed (`TrialVideo`); filming leaves their numbers unchanged.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim_bridge import Lab, LabConfig, perturb_goal

from ..io.lab_messages import object_array
from ..io.messages import as_recorded
from ..training.device import resolve_device
from ..training.train import checkpoint_config, load_policy
from .video import TrialVideo

NOISE_SEED = 2500  # the goal-noise generator of trial s is seeded with (s, NOISE_SEED)


@dataclass(frozen=True)
class Trial:
    seed: int
    success: bool
    unrecoverable: bool
    reason: str
    steps: int
    strain: float  # mean over steps of the map's mean |tangential strain| (px)
    video: str | None = None  # the trial's MP4, when filmed
    milestones: dict[str, bool] | None = None  # the task's stages reached at any step (`Task.milestones`)
    milestone_steps: dict[str, int] | None = None  # the step at which each reached stage first held


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for z = 1.96)."""
    if trials == 0:
        return (0.0, 1.0)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return (max(0.0, centre - half), min(1.0, centre + half))


def tangential_strain(tactile: np.ndarray) -> float:
    """Mean |(strain_x, strain_y)| over a GelSight map (px)."""
    return float(np.hypot(tactile[..., 1], tactile[..., 2]).mean())


def run_trial(policy_path: str, task: str, seed: int, noise: float = 0.0025, pad: str = "test",
              max_steps: int = 300, video: str | None = None, plan_ahead: int = 0, on_step=None,
              device: str = "cpu", overrides: tuple[str, ...] = ()) -> Trial:
    """One seeded rollout of the policy in a fresh lab; with ``video`` (a path) also its MP4. With
    ``plan_ahead`` (ticks) queued chunks are planned ahead as policy_node does (`ChunkQueue`); the
    lab waits for each step, so planning in the foreground gives the node's goals. ``on_step(lab,
    goal, info)``, if given, is called after each step (analyses that look inside a rollout).
    ``device``: where the policy runs (auto|cpu|cuda|cuda:N). ``overrides``: deployment settings
    (`load_policy`)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one trial per core; given back after, so in-process rollout checks leave training's
    try:
        return _rollout(load_policy(policy_path, device=device, overrides=overrides), task, seed, noise, pad, max_steps, video,
                        plan_ahead, on_step)
    finally:
        torch.set_num_threads(threads)


def _rollout(policy, task: str, seed: int, noise: float, pad: str, max_steps: int, video: str | None,
             plan_ahead: int, on_step) -> Trial:
    if plan_ahead:
        policy.plan_ahead(plan_ahead, background=False)
    cfg = policy.config
    rng = np.random.default_rng([seed, NOISE_SEED])
    strains = []
    with Lab(LabConfig(cameras=tuple(cfg.cameras), render=cfg.uses_vision, max_steps=max_steps)) as lab:
        obs = lab.reset(task, seed, pad=pad)
        policy.reset(seed)  # the policy's sampling noise too (DP), so a trial replays from its seed
        info, reached, first = {"done": False}, {}, {}
        with TrialVideo(video, lab, task, seed) if video else contextlib.nullcontext() as film:
            while not info["done"]:
                if cfg.uses_vision:  # the cameras as recorded: training data and policy_node see JPEG
                    obs = {**obs, "images": {name: as_recorded(rgb) for name, rgb in obs["images"].items()}}
                if cfg.objects:  # as /sim/object_poses carries them
                    obs = {**obs, "objects": object_array(task, lab.privileged_state()["objects"])}
                goal = perturb_goal(policy.select_action(obs), noise, rng)
                obs, info = lab.step(goal)
                strains.append(tangential_strain(obs["tactile"]))
                reached = {k: reached.get(k, False) or v for k, v in lab.milestones().items()}
                first.update({k: int(info["step"]) for k, v in reached.items() if v and k not in first})
                if film:
                    film.add(obs, info)
                if on_step:
                    on_step(lab, goal, info)
    return Trial(seed, bool(info["success"]), bool(info["unrecoverable"]), info["reason"], int(info["step"]),
                 float(np.mean(strains)), video, reached, first)


def summarize(trials: list[Trial]) -> dict:
    n, wins = len(trials), sum(t.success for t in trials)
    low, high = wilson_interval(wins, n)
    return {
        "trials": n,
        "success_rate": wins / n if n else 0.0,
        "wilson_95": [low, high],
        "failure_reasons": dict(Counter(t.reason for t in trials if not t.success)),
        "milestones": {k: sum(bool((t.milestones or {}).get(k)) for t in trials)
                       for k in dict.fromkeys(k for t in trials for k in t.milestones or {})},
        # where the time goes: the mean first step of each stage over the trials that reached it
        "milestone_mean_step": {k: float(np.mean(steps)) for k in dict.fromkeys(
            k for t in trials for k in t.milestone_steps or {})
            if (steps := [t.milestone_steps[k] for t in trials if k in (t.milestone_steps or {})])},
        "mean_episode_length": float(np.mean([t.steps for t in trials])) if n else 0.0,
        "strain_median": float(np.median([t.strain for t in trials])) if n else 0.0,
        "per_trial": [asdict(t) for t in trials],
    }


def _trial(kwargs: dict) -> Trial:
    return run_trial(**kwargs)


def video_paths(video_dir: Path | None, video_seeds, task: str, seeds: range) -> dict[int, str]:
    """Seed -> MP4 path of the trials to film: ``video_seeds`` (default: the first trial's seed)."""
    if video_dir is None:
        if video_seeds is not None:
            raise ValueError("video seeds were given without a video folder to write them to")
        return {}
    chosen = sorted(set(video_seeds) if video_seeds is not None else set(seeds[:1]))
    unknown = [s for s in chosen if s not in seeds]
    if unknown:
        raise ValueError(f"video seeds {unknown} are not among the trial seeds {seeds.start}..{seeds.stop - 1}")
    Path(video_dir).mkdir(parents=True, exist_ok=True)
    return {s: str(Path(video_dir) / f"{task}_seed{s}.mp4") for s in chosen}


def evaluate(policy_path: Path, task: str, trials: int = 20, noise: float = 0.0025, pad: str = "test",
             first_seed: int = 1000, workers: int = 2, max_steps: int = 300, video_dir: Path | None = None,
             video_seeds=None, plan_ahead: int = 0, device: str = "cpu", overrides: tuple[str, ...] = ()) -> dict:
    """``trials`` rollouts with seeds first_seed, first_seed + 1, ... (distinct from the demos'
    seeds by default), in ``workers`` processes. With ``video_dir``, the trials whose seeds are in
    ``video_seeds`` (default: the first trial's) are also filmed there as <task>_seed<seed>.mp4.
    ``plan_ahead``, ``device``, ``overrides``: see `run_trial`; the record names the overrides and
    the deployment settings they gave."""
    # clear errors before any worker starts: the device, the checkpoint and its overrides
    device = str(resolve_device(device))
    overrides = tuple(overrides)
    kind, config = checkpoint_config(policy_path, overrides)
    if plan_ahead:  # whether the policy can plan ahead depends on how it executes its chunks
        load_policy(policy_path, overrides=overrides).plan_ahead(plan_ahead, background=False)
    seeds = range(first_seed, first_seed + trials)
    videos = video_paths(video_dir, video_seeds, task, seeds)
    jobs = [dict(policy_path=str(policy_path), task=task, seed=seed, noise=noise, pad=pad, max_steps=max_steps,
                 video=videos.get(seed), plan_ahead=plan_ahead, device=device, overrides=overrides) for seed in seeds]
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            results = pool.map(_trial, jobs)
    else:
        results = [_trial(job) for job in jobs]
    return {"policy": str(policy_path), "kind": kind, "modality": config.modality, "task": task,
            "noise": noise, "pad": pad, "first_seed": first_seed, "plan_ahead": plan_ahead, "device": device,
            "overrides": list(overrides),
            "deployment": {k: getattr(config, k) for k in config.DEPLOYMENT_FIELDS},
            **summarize(results)}
