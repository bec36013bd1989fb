"""Does a policy see in the lab what it saw in training? A demo's first frame from its bag against
the same seed rendered live.

For each of the first N episodes: the lab is reset to the demo's task, seed and pad; the live
images go through the JPEG round trip the recorder applies (`vital.io.messages.as_recorded`) and the
dataset's resize; printed are the mean absolute pixel difference per camera, the EE state of both,
and the last goal of the policy's chunk from each beside the demo's goal at that step
(docs/results/recipe.md, "Why cell 1 misses").

    .venv/bin/python docs/results/analysis/deploy_match.py CKPT BAGS/<task> [--episodes 3]
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from sim_bridge import Lab, LabConfig
from vital.data.dataset import Preprocessing, fit, load_episodes
from vital.io.messages import as_recorded
from vital.training.train import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", help="a `vital train` checkpoint with cameras")
    parser.add_argument("bags", type=Path)
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args()
    policy = load_policy(args.policy).eval()
    cfg = policy.config
    with Lab(LabConfig(cameras=tuple(cfg.cameras))) as lab:
        for episode in load_episodes(args.bags, Preprocessing.of(cfg))[:args.episodes]:
            obs = lab.reset(episode.facts["task"], int(episode.facts["seed"]), pad=episode.facts.get("pad", "train"))
            obs = {**obs, "images": {c: as_recorded(obs["images"][c]) for c in cfg.cameras}}
            live = np.stack([fit(obs["images"][c], cfg.image_size) for c in cfg.cameras])
            recorded = episode.images[0]
            difference = [round(float(np.abs(recorded[i].astype(float) - live[i]).mean()), 2) for i in range(len(live))]
            from_live = policy.observation_batch(obs)
            from_bag = {**from_live, "state": torch.from_numpy(np.array(episode.state[0]))[None],
                        "images": torch.from_numpy(np.array(recorded)).float().div(255).permute(0, 3, 1, 2)[None]}
            step = min(cfg.horizon, len(episode)) - 1
            print(f"{episode.name}: pixel difference per camera {difference}; state bag {episode.state[0].round(4)} "
                  f"live {np.r_[obs['ee_pos'], obs['gripper_width']].round(4)}; chunk end from live "
                  f"{policy.predict_chunk(from_live)[0, -1].numpy().round(4)}, from bag "
                  f"{policy.predict_chunk(from_bag)[0, -1].numpy().round(4)}, demo goal {episode.goal[step].round(4)}")


if __name__ == "__main__":
    main()
