"""When do the demonstrations close the gripper, relative to the first GelSight contact?

A check of one explanation for the visuo-tactile cells never grasping (docs/results/README.md):
if the demos' goal is "closed" almost only while the gel already touches the plug, a policy that
reads the tactile map can predict the width from contact alone, and never starts a grasp.

    .venv/bin/python docs/results/analysis/grasp_contact.py [BAGS]   # default: bags/usb_plug
"""

import json
import sys
from pathlib import Path

import numpy as np

from vital.data.dataset import Preprocessing, load_episodes
from vital.training.train import make_config

CLOSED_BELOW = 0.01  # m: a goal width under this is a grasp (the operator opens to 25 mm, grasps with 0)
CONTACT_DEPTH = 1.0  # px of gel indentation anywhere on the map


def main(bags: Path) -> dict:
    # the tactile maps as the cpu profile sees them; cameras are not read (physics-only bags do)
    prep = Preprocessing.of(make_config("act", "cpu", "visuotactile"))
    episodes = load_episodes(bags, Preprocessing(cameras=(), tactile_size=prep.tactile_size))
    lags, pull_leads, before_contact, closed_without, closed_with, contact_frames = [], [], [], 0, 0, 0
    for e in episodes:
        closed = e.goal[:, 3] < CLOSED_BELOW
        pulling = np.diff(e.goal[:, 3], prepend=e.goal[0, 3]) < -1e-6  # the width goal falling
        touching = e.tactile[..., 0].astype(np.float32).reshape(len(e), -1).max(axis=1) > CONTACT_DEPTH
        if closed.any() and touching.any():
            first_contact = int(np.argmax(touching))
            lags.append(first_contact - int(np.argmax(closed)))
            pull_leads.append(first_contact - int(np.argmax(pulling)))
            before_contact.append(int(closed[:first_contact].sum()))
        closed_without += int((closed & ~touching).sum())
        closed_with += int((closed & touching).sum())
        contact_frames += int(touching.sum())
    return {"demos": len(episodes), "frames": int(sum(len(e) for e in episodes)),
            "first_contact_after_first_closing_goal_frames": {"median": float(np.median(lags)), "min": min(lags),
                                                              "max": max(lags)},
            # how many frames before the first contact the width goal starts to fall (the trigger pull)
            "first_contact_after_pull_start_frames": {"median": float(np.median(pull_leads)), "min": min(pull_leads),
                                                      "max": max(pull_leads),
                                                      "distinct": len(set(pull_leads))},
            "closed_goal_frames_before_first_contact_per_demo": {"median": float(np.median(before_contact)),
                                                                 "total": int(sum(before_contact))},
            "closed_goal_frames_without_contact": closed_without, "closed_goal_frames_with_contact": closed_with,
            "p_goal_closed_given_contact": closed_with / contact_frames,
            "p_goal_closed_given_no_contact": closed_without / (sum(len(e) for e in episodes) - contact_frames)}


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1] if len(sys.argv) > 1 else "bags/usb_plug")), indent=2))
