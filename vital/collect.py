"""`vital collect`: episode bags without DDS, stepping `Lab` in-process with the scripted operator.

Messages are built by vital.lab_messages and written by vital.bags, as in the ROS graph (with the
sim-only object poses, as sim_node publishes them and the recorder records them); stamps
advance 100 ms per step from the wall-clock time the episode started, so a bag made here looks like
a 10 Hz recording (it is made faster than real time).
"""

from __future__ import annotations

import time
from pathlib import Path

from tqdm import tqdm

from sim_bridge import Lab, LabConfig
from sim_bridge.cameras import intrinsics
from sim_bridge.operators import make_operator

from . import bags
from . import lab_messages as lm

STEP_NS = 100_000_000  # 10 Hz


def record_episode(lab: Lab, path: Path, task: str, seed: int, pad: str = "train") -> dict:
    """Run one scripted episode of (task, seed) and write it to the bag folder ``path``; after a
    success the recording goes on for the task's ``record_after_success`` steps."""
    obs = lab.reset(task, seed, pad=pad)
    after_success = lab.task.record_after_success
    operator = make_operator(task, seed)
    cfg = lab.config
    k = {name: intrinsics(lab.model, name, cfg.height, cfg.width) for name in cfg.cameras}
    writer = bags.EpisodeWriter(path, {"task": task, "seed": seed, "operator": "scripted", "pad": pad,
                                       "source": "vital collect", **lm.object_facts(task)})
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
        return lab.step(goal)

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
            height: int = 240, width: int = 320, progress: bool = True) -> list[dict]:
    """Record ``episodes`` scripted episodes with seeds first_seed, first_seed + 1, ... under out/<task>/."""
    if episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {episodes}")
    results = []
    with Lab(LabConfig(height=height, width=width)) as lab:
        bar = tqdm(range(episodes), desc=f"collect {task}", unit="episode", disable=not progress)
        for i in bar:
            result = record_episode(lab, bags.episode_dir(out, task), task, first_seed + i, pad)
            results.append(result)
            bar.set_postfix(success=f"{sum(r['success'] for r in results)}/{len(results)}")
    return results
