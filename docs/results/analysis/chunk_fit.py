"""How well does a policy fit its demos, on training against validation episodes?

For each frame index t given, the policy's chunk from frame t of every episode long enough (the
trainer's own split and windows, images through the encoders) against the demo's goals: the mean
x, y distance over the chunk, in mm. Equal errors on both sides and large ones: underfitting; small
on training and large on validation: memorising (docs/results/recipe.md, "Why cell 1 misses").

    .venv/bin/python docs/results/analysis/chunk_fit.py CKPT BAGS/<task> [--frames 0,20,60]
"""

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from vital.data.dataset import Preprocessing, load_episodes, split_episodes
from vital.training.train import load_policy, windows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", help="a `vital train` checkpoint")
    parser.add_argument("bags", type=Path)
    parser.add_argument("--frames", default="0,20,60", help="comma-separated frame indices")
    args = parser.parse_args()
    policy = load_policy(args.policy).eval()
    config = dataclasses.replace(policy.config, cache_features=False)  # the live encoders, as deployed
    split = split_episodes(load_episodes(args.bags, Preprocessing.of(config)), config.val_fraction, config.split_seed)
    for t in (int(x) for x in args.frames.split(",")):
        for name, group in zip(("train", "validation"), split):
            errors = [np.linalg.norm(policy.predict_chunk(windows(group, [(i, t)], config))[0].numpy()[:, :2]
                                     - ep.goal[t:t + config.horizon, :2], axis=1).mean() * 1000
                      for i, ep in enumerate(group) if len(ep) > t + config.horizon]
            print(f"frame {t}, {name}: chunk x-y error mean {np.mean(errors):.1f} mm, median {np.median(errors):.1f} "
                  f"({len(errors)} episodes)", flush=True)


if __name__ == "__main__":
    main()
