"""Does a trained ACT read the gripper width off the GelSight map? An intervention on its input.

grasp_contact.py found that in the demos the width goal is "closed" almost exactly while the gel
touches the plug. This probes the grid's trained ACT policies on the held-out demos around the
grasp: the demo's first closing goal comes at frame t* (no contact yet), the first contact at
t* + 1. It records whether the chunk predicted a few frames before t* plans the closing for
t* + 1 (a grasp has to be planned from the cameras: no earlier map shows contact). For frames before the grasp (t* - 3 .. t*) and while grasping (t* + 2 .. t* + 5) it
records the width of the first goal of the predicted chunk, with the frame's own observation and,
for policies with touch, with only the tactile map swapped: before the grasp for the map of a frame
in contact (t* + 3), while grasping for the map of the episode's first frame (no contact). If the
width follows the swapped map whatever the cameras show, the policy has learnt touch -> width.
It also replays ACT's temporal ensemble over the demo's frames (open loop) to give the width it
would execute at t*, t* + 1 and t* + 2. Last, the same for the release: the demo's first open goal
after the grasp (where the gel still touches the object), and, for policies with touch, the width
predicted there with a contact-free map.

    .venv/bin/python docs/results/analysis/width_probe.py [RUNS] [BAGS] [CELL,CELL...] > OUT.json
    # defaults: runs/reproduce/usb_plug_cpu bags/usb_plug, the six ACT cells
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

from grasp_contact import CLOSED_BELOW, CONTACT_DEPTH  # this script's folder is on sys.path
from vital.data.dataset import Preprocessing, load_episodes, split_episodes
from vital.models.policies.act.modeling_act import TemporalEnsembler
from vital.training.train import load_policy, windows

BEFORE, DURING = range(-3, 1), range(2, 6)  # frames relative to t*
CELLS = ["act_vision_random", "act_vision_vital", "act_visuotactile_random", "act_visuotactile_vital",
         "act_tactile_random", "act_tactile_vital"]


@torch.no_grad()
def widths(policy, episodes, picks, tactile_from=None, ahead: int = 0) -> np.ndarray:
    """Predicted width ``ahead`` steps after each (episode, frame) pick, from the chunk predicted
    there; ``tactile_from``: picks whose map replaces each one's."""
    batch = windows(episodes, picks, policy.config)
    if tactile_from is not None:
        batch["tactile"] = windows(episodes, tactile_from, policy.config)["tactile"]
    return policy.predict_chunk(batch)[:, ahead, 3].numpy()


@torch.no_grad()
def ensembled_widths(policy, episodes, onsets, start: int = -10, end: int = 3) -> dict:
    """The width ACT would execute at onset + d (its temporal ensemble over the chunks predicted at
    every frame from onset + start on), open loop on the demo's own observations: mean in mm."""
    config = policy.config
    executed = {d: [] for d in range(0, end)}
    for i, t in enumerate(onsets):
        frames = list(range(max(t + start, 0), min(t + end, len(episodes[i]))))
        chunks = policy.predict_chunk(windows(episodes, [(i, f) for f in frames], config)).numpy()
        ensembler = TemporalEnsembler(config.horizon, config.ensemble_k, config.ensembling)
        for f, chunk in zip(frames, chunks):
            width = ensembler(chunk)[3]
            if f - t in executed:
                executed[f - t].append(width)
    return {f"+{d}": round(1000 * float(np.mean(w)), 1) for d, w in executed.items() if w}


def event_probe(policy, episodes, onsets, closes: bool) -> dict:
    """At an onset (the demo's first goal of the new width), whether the policy predicts the new
    width there, plans it for onset + 1 in the chunks from a few frames before, and executes it."""
    def new_width(w):
        return float(np.mean((w < CLOSED_BELOW) == closes))

    at = [(i, t) for i, t in enumerate(onsets)]
    return {"predicted_at_onset": new_width(widths(policy, episodes, at)),
            "planned_for_onset_plus_1_from": {
                f"onset - {d}": new_width(widths(policy, episodes, [(i, t - d) for i, t in at], ahead=d + 1))
                for d in (1, 2, 3, 5)},
            "executed_width_mm_open_loop": ensembled_widths(policy, episodes, onsets),
            "demo_goal_width_mm": {f"+{d}": round(1000 * float(np.mean(w)), 1) for d in range(3)
                                   if (w := [episodes[i].goal[t + d, 3] for i, t in at if t + d < len(episodes[i])])}}


def touching(episode, t: int) -> bool:
    return bool(episode.tactile[t, ..., 0].astype(np.float32).max() > CONTACT_DEPTH)


def probe(path: Path, bags: Path) -> dict:
    policy = load_policy(path)
    config = policy.config
    _, held_out = split_episodes(load_episodes(bags, Preprocessing.of(config)), config.val_fraction, config.split_seed)
    episodes = [e for e in held_out if (e.goal[:, 3] < CLOSED_BELOW).any()]
    onsets = [int(np.argmax(e.goal[:, 3] < CLOSED_BELOW)) for e in episodes]
    before = [(i, t + d) for i, t in enumerate(onsets) for d in BEFORE]
    during = [(i, t + d) for i, t in enumerate(onsets) for d in DURING if t + d < len(episodes[i])]

    def closed(w):
        return float(np.mean(w < CLOSED_BELOW))

    out = {"held_out_demos": len(episodes),
           "demo_goal_closed": {"before": closed(np.array([episodes[i].goal[t, 3] for i, t in before])),
                                "during": closed(np.array([episodes[i].goal[t, 3] for i, t in during]))},
           "predicted_closed": {"before": closed(widths(policy, episodes, before)),
                                "during": closed(widths(policy, episodes, during))},
           "grasp": event_probe(policy, episodes, onsets, closes=True)}
    if config.uses_tactile:
        contact = [(i, onsets[i] + 3) for i, _ in before]
        no_contact = [(i, 0) for i, _ in during]
        out["predicted_closed_tactile_swapped"] = {
            "before, with a map in contact": closed(widths(policy, episodes, before, contact)),
            "during, with a map without contact": closed(widths(policy, episodes, during, no_contact))}
    # the release: the first open goal after the grasp, where the demo has one
    released = [(i, t + int(np.argmax(episodes[i].goal[t:, 3] >= CLOSED_BELOW))) for i, t in enumerate(onsets)
                if (episodes[i].goal[t:, 3] >= CLOSED_BELOW).any()]
    if released:
        kept = [episodes[i] for i, _ in released]
        out["release"] = {"demos": len(released),
                          "gel_in_contact_at_onset": float(np.mean([touching(episodes[i], r) for i, r in released])),
                          **event_probe(policy, kept, [r for _, r in released], closes=False)}
        if config.uses_tactile:
            at = [(k, r) for k, (_, r) in enumerate(released)]
            out["release"]["predicted_at_onset_with_a_map_without_contact"] = float(np.mean(
                widths(policy, kept, at, [(k, 0) for k, _ in at]) >= CLOSED_BELOW))
    return out


def main(runs: Path, bags: Path, cells: list[str] = CELLS) -> dict:
    torch.set_num_threads(1)
    return {cell: probe(runs / f"{cell}.pt", bags) for cell in cells if (runs / f"{cell}.pt").is_file()}


if __name__ == "__main__":
    args = sys.argv[1:] + [None, None, None]
    print(json.dumps(main(Path(args[0] or "runs/reproduce/usb_plug_cpu"), Path(args[1] or "bags/usb_plug"),
                          args[2].split(",") if args[2] else CELLS), indent=2))
