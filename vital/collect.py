"""`vital collect`: episode bags without DDS, stepping `Lab` in-process with the scripted operator.

Messages are built by vital.lab_messages and written by vital.bags, as in the ROS graph (with the
sim-only object poses, as sim_node publishes them and the recorder records them); stamps
advance 100 ms per step from the wall-clock time the episode started, so a bag made here looks like
a 10 Hz recording (it is made faster than real time).

``dart_noise`` (off by default) is DART-style corrective noise (Laskey et al. 2017): the lab executes
the operator's goal plus Gaussian noise of that std (m) on x, y, z, while the bag records the goal
the operator intended, so the demos show how to recover from the deviations a learnt policy makes.
``cameras`` (default: all six) chooses the rendered cameras; none gives physics-only bags (EE,
gripper, GelSight, goals and object poses), enough for the state modality and about three times
faster (docs/results/recipe.md).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sim_bridge import Lab, LabConfig, perturb_goal
from sim_bridge.cameras import intrinsics
from sim_bridge.operators import make_operator

from . import bags
from . import lab_messages as lm

STEP_NS = 100_000_000  # 10 Hz


def record_episode(lab: Lab, path: Path, task: str, seed: int, pad: str = "train", dart_noise: float = 0.0) -> dict:
    """Run one scripted episode of (task, seed) and write it to the bag folder ``path``; after a
    success the recording goes on for the task's ``record_after_success`` steps. ``dart_noise``:
    std (m) of the noise on the executed goals (the recorded goal is the operator's)."""
    if not (np.isfinite(dart_noise) and dart_noise >= 0):
        raise ValueError(f"dart_noise must be a finite std in m >= 0, got {dart_noise}")
    obs = lab.reset(task, seed, pad=pad)
    after_success = lab.task.record_after_success
    operator = make_operator(task, seed)
    noise = np.random.default_rng([seed, 7211])  # its own stream: the operator's draws are unchanged
    cfg = lab.config
    k = {name: intrinsics(lab.model, name, cfg.height, cfg.width) for name in cfg.cameras}
    facts = {"task": task, "seed": seed, "operator": "scripted", "pad": pad, "source": "vital collect",
             **({"dart_noise": dart_noise} if dart_noise else {}), **lm.object_facts(task)}
    writer = bags.EpisodeWriter(path, facts)
    start_ns = time.time_ns()

    def record_and_step(obs: dict, step: int) -> tuple[dict, dict]:
        ns = start_ns + step * STEP_NS
        truth = lab.privileged_state()
        objects = lm.object_poses_message(ns, task, truth["objects"])  # before the operator sees it
        goal = operator.act(truth)
        pairs = lm.state_messages(ns, obs) + lm.goal_messages(ns, goal) + [objects]
        for name, rgb in obs["images"].items():
            pairs += lm.camera_messages(ns, name, rgb, k[name], raw=False)
        if obs["tactile"] is not None:
            pairs += lm.tactile_messages(ns, obs["tactile"])
        for topic, data in pairs:
            writer.write(topic, ns, data)
        return lab.step(perturb_goal(goal, dart_noise, noise))

    info = {"done": False, "step": 0}
    try:
        while not info["done"]:
            obs, info = record_and_step(obs, info["step"])
        outcome = info
        for _ in range(after_success if outcome["success"] else 0):
            obs, info = record_and_step(obs, info["step"])
    except BaseException:
        writer.discard()  # an interrupted collect leaves no half episode behind
        raise
    writer.close(success=outcome["success"], steps=info["step"], outcome_step=outcome["step"], reason=outcome["reason"])
    return {"path": str(path), "seed": seed, "steps": info["step"], "outcome_step": outcome["step"],
            "success": outcome["success"]}


def collect(task: str, episodes: int, out: Path, first_seed: int = 0, pad: str = "train",
            height: int = 240, width: int = 320, progress: bool = True, cameras: tuple[str, ...] | None = None,
            dart_noise: float = 0.0) -> list[dict]:
    """Record ``episodes`` scripted episodes with seeds first_seed, first_seed + 1, ... under out/<task>/;
    ``cameras`` None records all six, () none."""
    if episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {episodes}")
    results = []
    chosen = {} if cameras is None else {"cameras": tuple(cameras), "render": bool(cameras)}
    with Lab(LabConfig(height=height, width=width, **chosen)) as lab:
        bar = tqdm(range(episodes), desc=f"collect {task}", unit="episode", disable=not progress)
        for i in bar:
            result = record_episode(lab, bags.episode_dir(out, task), task, first_seed + i, pad, dart_noise)
            results.append(result)
            bar.set_postfix(success=f"{sum(r['success'] for r in results)}/{len(results)}")
    return results
