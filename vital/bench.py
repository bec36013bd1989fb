"""Benchmarks of the simulated lab. They print figures; nothing here asserts on time."""

from __future__ import annotations

import os
import time

import cv2
import numpy as np
from tqdm import tqdm

from sim_bridge import Lab, LabConfig
from sim_bridge.cameras import CAMERA_NAMES
from sim_bridge.operators import run_episode


def bench_sim(task: str, height: int = 240, width: int = 320, seed: int = 0, repeats: int = 2) -> dict:
    """Real-time factors of one scripted episode replayed with and without the six cameras.

    physics_rtf: simulated seconds per wall-clock second of physics + impedance control alone.
    cameras_rtf: the same with all six cameras rendered at every 10 Hz step.
    sensors_rtf: the same with the six cameras and the GelSight at every 10 Hz step.
    Each figure is the best of ``repeats`` replays of the same goals.
    """
    lab = Lab(LabConfig(height=height, width=width, render=False, tactile=False))
    goals: list[np.ndarray] = []
    run_episode(lab, task, seed, on_step=lambda obs, goal, info: goals.append(goal))
    sim_seconds = len(goals) / lab.config.control_hz

    def replay(render: bool, tactile: bool) -> float:
        lab.config.render, lab.config.tactile = render, tactile
        best = np.inf
        for _ in range(repeats):
            lab.reset(task, seed)
            start = time.perf_counter()
            for goal in goals:
                lab.step(goal)
            best = min(best, time.perf_counter() - start)
        return best

    physics = replay(render=False, tactile=False)
    cameras = replay(render=True, tactile=False)
    sensors = replay(render=True, tactile=True)
    frames = 60  # camera frames alone, on the final state
    start = time.perf_counter()
    for i in range(frames):
        lab.cameras.render(lab.data, CAMERA_NAMES[i % len(CAMERA_NAMES)])
    ms_per_frame = 1000 * (time.perf_counter() - start) / frames
    lab.close()
    return {
        "task": task, "height": height, "width": width, "steps": len(goals), "cameras": len(CAMERA_NAMES),
        "sim_seconds": sim_seconds,
        "physics_rtf": sim_seconds / physics,
        "cameras_rtf": sim_seconds / cameras,
        "sensors_rtf": sim_seconds / sensors,
        "ms_per_step_physics": 1000 * physics / len(goals),
        "ms_per_step_sensors": 1000 * sensors / len(goals),
        "ms_per_camera_frame": ms_per_frame,
    }


def bench_operators(tasks: list[str], episodes: int, first_seed: int = 0, goal_noise: float = 0.0,
                    blind: bool = False) -> dict:
    """Scripted success rate and episode length per task over seeds first_seed .. first_seed + episodes,
    optionally with Gaussian goal noise (m) and, for usb_plug, the blind (no-feedback) operator."""
    results = {}
    with Lab(LabConfig(render=False, tactile=False)) as lab:
        for task in tasks:
            runs = [run_episode(lab, task, seed, goal_noise=goal_noise, blind=blind)
                    for seed in tqdm(range(first_seed, first_seed + episodes), desc=task, leave=False)]
            lengths = np.array([r["steps"] for r in runs])
            failures = [{"seed": r["seed"], "reason": r["reason"]} for r in runs if not r["success"]]
            results[task] = {
                "episodes": episodes, "goal_noise": goal_noise, "blind": blind,
                "success_rate": float(np.mean([r["success"] for r in runs])),
                "mean_length": float(lengths.mean()),
                "min_length": int(lengths.min()),
                "max_length": int(lengths.max()),
                "failures": failures,
            }
    return results


def bench_gelsight(task: str = "usb_plug", seed: int = 0, pad: str = "train", one_core: bool = True) -> dict:
    """Milliseconds per simulated GelSight frame over the states of one scripted episode.

    The episode is simulated first; its states are then replayed into a mirror lab and only the
    sensor update is timed. With ``one_core`` the process (OpenCV and Mesa's threads included) is
    pinned to one CPU.
    """
    if one_core:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        cv2.setNumThreads(1)
    with Lab(LabConfig(render=False, tactile=False)) as sim, Lab(LabConfig(render=False, tactile=False)) as mirror:
        states: list[np.ndarray] = []
        run_episode(sim, task, seed, on_step=lambda obs, goal, info: states.append(sim.physics_state()))
        mirror.reset(task, seed, pad=pad)
        sensor = mirror.gelsight
        sensor.update(mirror.data)  # creates the renderer outside the timing
        times, in_contact = [], []
        for state in states:
            mirror.load_state(state)  # (tactile is off in the mirror, so only the timed call senses)
            start = time.perf_counter()
            sensor.update(mirror.data)
            times.append(1000 * (time.perf_counter() - start))
            in_contact.append(sensor.normal_force > 0)
    times, in_contact = np.array(times), np.array(in_contact)
    return {
        "task": task, "pad": pad, "frames": len(times), "frames_in_contact": int(in_contact.sum()),
        "one_core": one_core,
        "ms_per_frame": float(times.mean()),
        "p95_ms": float(np.percentile(times, 95)),
        "ms_per_frame_in_contact": float(times[in_contact].mean()) if in_contact.any() else None,
        "ms_per_frame_no_contact": float(times[~in_contact].mean()) if (~in_contact).any() else None,
    }


def bench_pretrain(bags, profile: str, steps: int = 10, overrides: list[str] | None = None, cache_dir=None) -> dict:
    """Pretraining throughput (images/s through both encoders, forward + backward + step), peak
    resident memory, and how fast the cached dataset serves samples (one timestep of all cameras
    + tactile + position = one sample)."""
    import resource

    import torch

    from .dataset import Preprocessing, load_episodes, normalisation_stats
    from .pretrain import Normaliser, build_model, contrastive_loss, gather, make_config, step_picks

    config = make_config(profile, overrides)
    if config.threads:
        torch.set_num_threads(config.threads)
    min_length = (config.n_samples - 1) * config.dt_min + 1
    episodes = load_episodes(bags, Preprocessing.of(config), cache_dir, min_length=min_length)
    norm = Normaliser(normalisation_stats(episodes))

    start, samples = time.perf_counter(), 0
    while time.perf_counter() - start < 3.0:
        picks = step_picks(config, episodes, samples)
        gather(episodes, picks, norm)
        samples += sum(len(steps) for _, steps in picks)
    loader_rate = samples / (time.perf_counter() - start)

    model = build_model(config)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr_encoder)
    timings = []
    for step in range(steps + 1):
        batch = gather(episodes, step_picks(config, episodes, step), norm)
        begin = time.perf_counter()
        loss = contrastive_loss(*model(*batch), config.temperature)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        timings.append(time.perf_counter() - begin)
    per_step = float(np.mean(timings[1:]))  # the first step warms up
    images = config.episodes_per_step * config.n_samples * (len(config.cameras) + 1)
    return {
        "profile": profile, "image_size": list(config.image_size), "tactile_size": list(config.tactile_size),
        "cameras": len(config.cameras), "images_per_step": images, "threads": torch.get_num_threads(),
        "seconds_per_step": per_step, "images_per_second": images / per_step,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "loader_samples_per_second": loader_rate,
    }


def bench_policy(path, steps: int = 60, threads: int = 2, task: str = "usb_plug") -> dict:
    """Inference latency of ``policy.select_action`` per 10 Hz control step, on live lab
    observations (the time policy_node spends per step; rendering not included)."""
    import torch

    from .train import load_policy

    torch.set_num_threads(threads)
    policy = load_policy(path)
    cfg = policy.config
    times = []
    with Lab(LabConfig(height=240, width=320, tactile=cfg.uses_tactile)) as lab:
        obs = lab.reset(task, 0)
        policy.reset()
        for _ in range(steps):
            start = time.perf_counter()
            goal = policy.select_action(obs)
            times.append(1000 * (time.perf_counter() - start))
            obs, info = lab.step(goal)
            if info["done"]:
                obs = lab.reset(task, info["step"])
                policy.reset()
    times = np.array(times[1:])  # the first call builds lazily
    return {"policy": policy.name, "modality": cfg.modality, "threads": threads, "steps": len(times),
            "p50_ms": float(np.percentile(times, 50)), "p95_ms": float(np.percentile(times, 95)),
            "max_ms": float(times.max())}
