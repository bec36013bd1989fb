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
