"""Do a bag's recorded goals, replayed in a fresh lab, reproduce the recording?

A check of the data and control path under the learnt policies (docs/results/recipe.md): if the
goal the dataset pairs with observation i is the goal the lab executed after it, replaying the
goals of a demo recorded without DART noise in a lab reset to the same task, seed and pad gives
the recorded EE positions again (the lab is deterministic) and the same outcome at the same step.

    .venv/bin/python docs/results/analysis/replay_demos.py BAGS/<task> [--episodes N]
"""

import argparse
import json
from pathlib import Path

import numpy as np

from sim_bridge import Lab, LabConfig
from vital.io import bags
from vital.data.dataset import Preprocessing, load_episode
from vital.training.train import recorded_task


def replay(episode, lab: Lab, task: str) -> dict:
    """Step the lab through ``episode``'s goals; the largest EE deviation from the recording (m)."""
    obs = lab.reset(task, int(episode.facts["seed"]), pad=episode.facts.get("pad", "train"))
    deviation, info = float(np.abs(obs["ee_pos"] - episode.state[0, :3]).max()), {"success": False, "step": 0}
    for i in range(len(episode) - 1):
        obs, info = lab.step(episode.goal[i])
        deviation = max(deviation, float(np.abs(obs["ee_pos"] - episode.state[i + 1, :3]).max()))
        if info["done"]:
            break
    return {"episode": Path(episode.name).name, "seed": int(episode.facts["seed"]), "recorded_outcome_step":
            int(episode.facts.get("outcome_step", -1)), "replayed_success": bool(info["success"]),
            "replayed_step": int(info["step"]), "max_ee_deviation_m": deviation}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bags", type=Path, help="a task's folder of episode bags (recorded without --dart-noise)")
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    task = recorded_task(args.bags)
    paths = bags.scan(args.bags)["finished"][: args.episodes]
    episodes = [load_episode(path, Preprocessing(cameras=(), tactile=False)) for path in paths]
    if any(e.facts.get("dart_noise") for e in episodes):
        raise SystemExit(f"{args.bags}: recorded with DART noise; its executed goals are not the recorded ones")
    with Lab(LabConfig(cameras=(), render=False, tactile=False)) as lab:
        print(json.dumps([replay(e, lab, task) for e in episodes], indent=2))


if __name__ == "__main__":
    main()
