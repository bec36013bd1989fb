"""Benchmarks of the simulated lab: real-time factors, the arm's hold, the scripted operators, the GelSight model."""

from __future__ import annotations

import itertools
import os
import time

import cv2
import numpy as np
from tqdm import tqdm

from sim_bridge import Lab, LabConfig
from sim_bridge.cameras import CAMERA_NAMES
from sim_bridge.operators import run_episode

from ..io import bags, messages, topics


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
    controller_us, physics_us = _tick_split(lab, task, seed, goals[:100])
    lab.close()
    return {
        "task": task, "height": height, "width": width, "steps": len(goals), "cameras": len(CAMERA_NAMES),
        "us_per_tick_controller": controller_us, "us_per_tick_physics": physics_us,
        "sim_seconds": sim_seconds,
        "physics_rtf": sim_seconds / physics,
        "cameras_rtf": sim_seconds / cameras,
        "sensors_rtf": sim_seconds / sensors,
        "ms_per_step_physics": 1000 * physics / len(goals),
        "ms_per_step_sensors": 1000 * sensors / len(goals),
        "ms_per_camera_frame": ms_per_frame,
    }


def _tick_split(lab: Lab, task: str, seed: int, goals, calls: int = 5000) -> tuple[float, float]:
    """Microseconds per 1 kHz tick in the impedance controller (torques computed and applied) and
    in MuJoCo's ``mj_step1`` + ``mj_step2``, from the state after replaying ``goals`` (mid-task,
    the plug in the fingers for usb_plug), holding the last goal."""
    import mujoco

    lab.config.render = lab.config.tactile = False
    lab.reset(task, seed)
    for goal in goals:
        lab.step(goal)
    controller, start = 0.0, time.perf_counter()
    for _ in range(calls):  # Lab._tick, with the controller's share timed inside it
        mujoco.mj_step1(lab.model, lab.data)
        before = time.perf_counter()
        lab.controller.apply()
        controller += time.perf_counter() - before
        mujoco.mj_step2(lab.model, lab.data)
    physics = time.perf_counter() - start - controller
    return 1e6 * controller / calls, 1e6 * physics / calls


def bench_workspace(low=None, high=None, task: str = "cube_stack", settle_steps: int = 40,
                    hold_steps: int = 20, bags=None) -> dict:
    """How steadily the arm holds a goal at each corner of a workspace box (default: the lab's).

    Each corner is approached from the task's home pose for ``settle_steps`` 10 Hz steps, then held
    for ``hold_steps``; ``max_error_mm`` is the hand's largest distance from the corner while held,
    ``peak_to_peak_mm`` the largest swing along one axis (an oscillation, rather than an offset).
    With ``bags`` (a folder of episode bags) it adds the box the demonstrations' goals span.
    """
    box = {"workspace_low": tuple(low)} if low is not None else {}
    box |= {"workspace_high": tuple(high)} if high is not None else {}
    config = LabConfig(render=False, tactile=False, **box)
    corners = []
    with Lab(config) as lab:
        for corner in itertools.product(*zip(config.workspace_low, config.workspace_high)):
            lab.reset(task, seed=0)
            goal = [*corner, 0.04]
            for _ in range(settle_steps):
                lab.step(goal)
            held = np.array([lab.step(goal)[0]["ee_pos"] for _ in range(hold_steps)])
            corners.append({
                "corner": [round(c, 3) for c in corner],
                "max_error_mm": 1000 * float(np.linalg.norm(held - corner, axis=1).max()),
                "peak_to_peak_mm": 1000 * float(np.ptp(held, axis=0).max()),
            })
    result = {
        "task": task, "low": list(config.workspace_low), "high": list(config.workspace_high),
        "settle_steps": settle_steps, "hold_steps": hold_steps, "corners": corners,
        "worst_error_mm": max(c["max_error_mm"] for c in corners),
    }
    if bags is not None:
        result["demo_goals"] = demo_goal_extent(bags)
    return result


def demo_goal_extent(root) -> dict:
    """The box spanned by the goal positions sent in every finished episode bag under ``root``."""
    episodes = bags.scan(root)["finished"]
    if not episodes:
        raise ValueError(f"{root}: no finished episode bags")
    goals = np.array([messages.pose_position(message) for path in tqdm(episodes, desc="demo goals", unit="bag")
                      for _, _, message in bags.read_messages(path, {topics.GOAL_POSE})])
    return {"episodes": len(episodes), "goals": len(goals),
            "low": [round(float(v), 4) for v in goals.min(axis=0)],
            "high": [round(float(v), 4) for v in goals.max(axis=0)]}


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
