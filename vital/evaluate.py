"""`vital eval`: a trained policy's success rate in the lab, as the paper evaluates it.

Each trial is a seeded rollout: reset the lab (task, seed, gel pad), then the policy's goal plus
Gaussian noise (paper: std 2.5 mm on the position) every 10 Hz step until success, an
unrecoverable state or the step limit (300). Reported: success rate with a Wilson 95% interval,
failure reasons, mean episode length and the force metric (per trial the mean absolute tangential
strain per step, |(strain_x, strain_y)| averaged over the GelSight map; the median over trials).
Trials run in worker processes; the same seeds give the same numbers.
"""

from __future__ import annotations

import math
import multiprocessing
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

NOISE_SEED = 2500  # the goal-noise generator of trial s is seeded with (s, NOISE_SEED)


@dataclass(frozen=True)
class Trial:
    seed: int
    success: bool
    unrecoverable: bool
    reason: str
    steps: int
    strain: float  # mean over steps of the map's mean |tangential strain| (px)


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
              max_steps: int = 300) -> Trial:
    """One seeded rollout of the policy in a fresh lab."""
    import torch

    from sim_bridge import Lab, LabConfig

    from .train import load_policy

    torch.set_num_threads(1)
    policy = load_policy(policy_path)
    cfg = policy.config
    rng = np.random.default_rng([seed, NOISE_SEED])
    strains = []
    with Lab(LabConfig(cameras=tuple(cfg.cameras), render=cfg.uses_vision, max_steps=max_steps)) as lab:
        obs = lab.reset(task, seed, pad=pad)
        policy.reset()
        info = {"done": False}
        while not info["done"]:
            goal = np.array(policy.select_action(obs), dtype=float)
            goal[:3] += rng.normal(0.0, noise, 3) if noise > 0 else 0.0
            obs, info = lab.step(goal)
            strains.append(tangential_strain(obs["tactile"]))
    return Trial(seed, bool(info["success"]), bool(info["unrecoverable"]), info["reason"], int(info["step"]),
                 float(np.mean(strains)))


def summarize(trials: list[Trial]) -> dict:
    n, wins = len(trials), sum(t.success for t in trials)
    low, high = wilson_interval(wins, n)
    return {
        "trials": n,
        "success_rate": wins / n if n else 0.0,
        "wilson_95": [low, high],
        "failure_reasons": dict(Counter(t.reason for t in trials if not t.success)),
        "mean_episode_length": float(np.mean([t.steps for t in trials])) if n else 0.0,
        "strain_median": float(np.median([t.strain for t in trials])) if n else 0.0,
        "per_trial": [asdict(t) for t in trials],
    }


def _trial(args) -> Trial:
    return run_trial(*args)


def evaluate(policy_path: Path, task: str, trials: int = 20, noise: float = 0.0025, pad: str = "test",
             first_seed: int = 1000, workers: int = 2, max_steps: int = 300) -> dict:
    """``trials`` rollouts with seeds first_seed, first_seed + 1, ... (distinct from the demos'
    seeds by default), in ``workers`` processes."""
    from .train import load_policy

    policy = load_policy(policy_path)  # a clear error before any worker starts
    jobs = [(str(policy_path), task, first_seed + i, noise, pad, max_steps) for i in range(trials)]
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            results = pool.map(_trial, jobs)
    else:
        results = [_trial(job) for job in jobs]
    return {"policy": str(policy_path), "kind": policy.name, "modality": policy.config.modality, "task": task,
            "noise": noise, "pad": pad, "first_seed": first_seed, **summarize(results)}
