"""`vital collect`: episode bags without DDS, stepping `Lab` in-process with the scripted operator.

Messages are built by vital.io.lab_messages and written by vital.io.bags, as in the ROS graph (with the
sim-only object poses, as sim_node publishes them and the recorder records them); stamps
advance 100 ms per step from the wall-clock time the episode started, so a bag made here looks like
a 10 Hz recording (it is made faster than real time).

``dart_noise`` (off by default) is DART-style corrective noise (Laskey et al. 2017): the lab executes
the operator's goal plus Gaussian noise of that std (m) on x, y, z, while the bag records the goal
the operator intended, so the demos show how to recover from the deviations a learnt policy makes.
``cameras`` (default: all six) chooses the rendered cameras; none gives physics-only bags (EE,
gripper, GelSight, goals and object poses), enough for the state modality and about three times
faster (docs/results/recipe.md). Every bag also holds the TF tree (/tf each step; /tf_static and
/robot_description once, at the first step) and, unless ``tactile_preview`` is off, the GelSight's
rgb8 preview, so that Foxglove shows an episode from its bag alone. ``workers`` shares the seeds among processes; the episodes
still land in seed order.
"""

from __future__ import annotations

import multiprocessing
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sim_bridge import Lab, LabConfig, RecordingEnd, perturb_goal
from sim_bridge.cameras import intrinsics
from sim_bridge.gelsight import lab_preview
from sim_bridge.operators import make_operator

from . import bags
from . import lab_messages as lm
from .files import writable_folder

STEP_NS = 1_000_000_000 // LabConfig.control_hz  # a step per goal: 100 ms at 10 Hz


def record_episode(lab: Lab, path: Path, task: str, seed: int, pad: str = "train", dart_noise: float = 0.0,
                   tactile_preview: bool = True) -> dict:
    """Run one scripted episode of (task, seed) and write it to the bag folder ``path``; after a
    success the recording goes on for the task's ``record_after_success`` steps. ``dart_noise``:
    std (m) of the noise on the executed goals (the recorded goal is the operator's);
    ``tactile_preview``: also record the GelSight's rgb8 preview."""
    if not (np.isfinite(dart_noise) and dart_noise >= 0):
        raise ValueError(f"dart_noise must be a finite std in m >= 0, got {dart_noise}")
    obs = lab.reset(task, seed, pad=pad)
    end = RecordingEnd(lab.task)
    operator = make_operator(task, seed)
    noise = np.random.default_rng([seed, 7211])  # its own stream: the operator's draws are unchanged
    cfg = lab.config
    k = {name: intrinsics(lab.model, name, cfg.height, cfg.width) for name in cfg.cameras}
    facts = {"task": task, "seed": seed, "operator": "scripted", "pad": pad, "source": "vital collect",
             **({"dart_noise": dart_noise} if dart_noise else {}), **lm.object_facts(task)}
    writer = bags.EpisodeWriter(path, facts)
    start_ns = time.time_ns()
    static = lm.static_messages(start_ns, lab.static_frames(), lab.robot_description())

    def record_and_step(obs: dict, step: int) -> tuple[dict, dict]:
        ns = start_ns + step * STEP_NS
        truth = lab.privileged_state()
        objects = lm.object_poses_message(ns, task, truth["objects"])  # before the operator sees it
        goal = operator.act(truth)
        pairs = (static if step == 0 else []) + lm.state_messages(ns, obs) + [lm.tf_message(ns, lab.moving_frames())]
        pairs += lm.goal_messages(ns, goal) + [objects]
        for name, rgb in obs["images"].items():
            pairs += lm.camera_messages(ns, name, rgb, k[name], raw=False)
        if obs["tactile"] is not None:
            pairs += lm.tactile_messages(ns, obs["tactile"], lab_preview(obs["tactile"]) if tactile_preview else None)
        for topic, data in pairs:
            writer.write(topic, ns, data)
        return lab.step(perturb_goal(goal, dart_noise, noise))

    info = {"done": False, "step": 0}
    try:
        while not info["done"]:
            obs, info = record_and_step(obs, info["step"])
            info = end.update(info)
        outcome = end.outcome
    except BaseException:
        writer.discard()  # an interrupted collect leaves no half episode behind
        raise
    writer.close(success=outcome["success"], steps=info["step"], outcome_step=outcome["step"], reason=outcome["reason"])
    return {"path": str(path), "seed": seed, "steps": info["step"], "outcome_step": outcome["step"],
            "success": outcome["success"]}


def collect(task: str, episodes: int, out: Path, first_seed: int = 0, pad: str = "train",
            height: int = 240, width: int = 320, progress: bool = True, cameras: tuple[str, ...] | None = None,
            dart_noise: float = 0.0, workers: int = 1, tactile_preview: bool = True) -> list[dict]:
    """Record ``episodes`` scripted episodes with seeds first_seed, first_seed + 1, ... under out/<task>/;
    ``cameras`` None records all six, () none. With ``workers`` > 1 the seeds are shared among that
    many processes, each recording into a staging folder of its own under out/; the finished
    episodes then move into out/<task>/ in seed order, so the folder reads as one process made it."""
    if episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {episodes}")
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    seeds = list(range(first_seed, first_seed + episodes))
    writable_folder(out, "bag root")
    job = dict(task=task, out=str(out), pad=pad, height=height, width=width, cameras=cameras, dart_noise=dart_noise,
               tactile_preview=tactile_preview)
    if workers == 1:
        return _collect_seeds(seeds, progress=progress, **job)
    return _collect_parallel(seeds, workers, progress, job)


def _collect_seeds(seeds: list[int], task: str, out: str, pad: str, height: int, width: int,
                   cameras: tuple[str, ...] | None, dart_noise: float, tactile_preview: bool = True,
                   progress: bool = False) -> list[dict]:
    results = []
    chosen = {} if cameras is None else {"cameras": tuple(cameras), "render": bool(cameras)}
    with Lab(LabConfig(height=height, width=width, **chosen)) as lab:
        bar = tqdm(seeds, desc=f"collect {task}", unit="episode", disable=not progress)
        for seed in bar:
            result = record_episode(lab, bags.episode_dir(Path(out), task), task, seed, pad, dart_noise, tactile_preview)
            results.append(result)
            bar.set_postfix(success=f"{sum(r['success'] for r in results)}/{len(results)}")
    return results


def _collect_staged(args: tuple[list[int], dict]) -> list[dict]:
    seeds, job = args
    return _collect_seeds(seeds, **job)


def _collect_parallel(seeds: list[int], workers: int, progress: bool, job: dict) -> list[dict]:
    out, task = Path(job["out"]), job["task"]
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".collect-", dir=out))
    shares = [seeds[i::workers] for i in range(workers)]  # interleaved: the workers finish together
    jobs = [(share, {**job, "out": str(staging / f"worker{i}")}) for i, share in enumerate(shares) if share]
    if progress:
        print(f"collect {task}: {len(seeds)} episodes in {len(jobs)} processes")
    try:
        with multiprocessing.get_context("spawn").Pool(len(jobs)) as pool:
            results = [r for part in pool.map(_collect_staged, jobs) for r in part]
    finally:  # whatever finished moves in, also after an error or Ctrl-C
        finished = sorted((int(bags.read_metadata(p)["custom_data"]["seed"]), p) for p in
                          (q for w in staging.iterdir() for q in bags.scan(w)["finished"]))
        moved = {}
        for seed, path in finished:
            target = bags.episode_dir(out, task)
            target.parent.mkdir(parents=True, exist_ok=True)
            path.rename(target)
            moved[str(path)] = str(target)
        shutil.rmtree(staging, ignore_errors=True)
    results = sorted(results, key=lambda r: r["seed"])
    for r in results:
        r["path"] = moved.get(r["path"], r["path"])
    return results
