"""Why does a stacking policy that holds the block over the lower one never stack? A look inside its
closed-loop trials.

Reruns the evaluation trials of a grid cell that held the top block over the lower one (seeds,
noise and pad from the cell's entry in the grid's RECORD, docs/results/<task>_<profile>.json;
`vital.eval.evaluate.run_trial`, with the cell's checkpoint from RUNS,
so the same rollouts) and follows, at each step, where the top block is in the lower block's frame
and whether the fingers hold it. For each trial it reports how long the block rested on the lower
one, the widest goal sent while it was over it (the fingers let go only of a goal wider than the
block), each release (both pads held the block, then not) with the block's offset and gap over the
lower block then and 10 steps later, and where the block was at the end.

    .venv/bin/python docs/results/analysis/place_probe.py RECORD RUNS CELL[,CELL...] [TRIALS] > OUT.json
    # e.g. docs/results/cube_stack_cpu.json runs/reproduce/cube_stack_cpu act_vision_random,act_vision_vital 8
"""

import json
import sys
from pathlib import Path

import numpy as np

from sim_bridge.tasks.base import tilt
from vital.eval.evaluate import run_trial
from vital.eval.reproduce import load_store

SETTLE = 10  # steps after a release at which the block's place is read


def local_offset(task, data) -> np.ndarray:
    """The top block's centre in the lower block's frame, z as the gap between their faces (m)."""
    local = data.xmat[task.bottom].reshape(3, 3).T @ (data.xpos[task.top] - data.xpos[task.bottom])
    return np.array([local[0], local[1], local[2] - task.bottom_half[2] - task.top_half[2]])


def follow(policy: Path, protocol: dict, seed: int) -> dict:
    steps = []

    def on_step(lab, goal, info):
        task, data = lab.task, lab.data
        steps.append({"held": task.grasped(data, task.top), "offset": local_offset(task, data),
                      "block_width": 2 * float(task.top_half[1]),
                      "goal_width": float(goal[3]), "over": lab.milestones()["over_base"],
                      "upright": bool(tilt(data.xmat[task.top]) < np.deg2rad(10))})

    trial = run_trial(str(policy), protocol["task"], seed, protocol["noise"], protocol["pad"],
                      protocol["max_steps"], on_step=on_step)
    releases = []
    for i in range(1, len(steps)):
        if steps[i - 1]["held"] and not steps[i]["held"]:
            later = steps[min(i + SETTLE, len(steps) - 1)]
            releases.append({"step": i, "offset_mm": np.round(steps[i - 1]["offset"] * 1000, 1).tolist(),
                             "was_over": steps[i - 1]["over"],
                             "offset_mm_10_steps_later": np.round(later["offset"] * 1000, 1).tolist()})
    over = [s for s in steps if s["over"]]
    # the goals sent while the block was over the base: each step's goal acts on the previous state
    goals_over = [later["goal_width"] for s, later in zip(steps, steps[1:]) if s["over"]]
    block_width = steps[0]["block_width"]
    end = steps[-1]
    return {"seed": seed, "steps": trial.steps, "success": trial.success, "milestones": trial.milestones,
            "steps_over_base": len(over),
            "widest_goal_mm_while_over_base": round(max(goals_over) * 1000, 1) if goals_over else None,
            "goal_wider_than_block_while_over_base": any(w > block_width for w in goals_over),
            "steps_resting_on_base": int(sum(s["over"] and abs(s["offset"][2]) < 0.002 for s in steps)),
            "gap_mm_while_over_base": [round(float(min(s["offset"][2] for s in over)) * 1000, 1),
                                       round(float(max(s["offset"][2] for s in over)) * 1000, 1)] if over else None,
            "releases": releases,
            "end": {"offset_mm": np.round(end["offset"] * 1000, 1).tolist(), "held": end["held"],
                    "upright": end["upright"]}}


def probe(record: Path, runs: Path, cell: str, trials: int) -> dict:
    evaluation = load_store(record)["cells"][cell]
    seeds = [t["seed"] for t in evaluation["per_trial"] if t["milestones"]["over_base"]][:trials]
    followed = [follow(runs / f"{cell}.pt", evaluation["protocol"], seed) for seed in seeds]
    by_seed = {t["seed"]: t for t in evaluation["per_trial"]}
    return {"trials_over_base": len(seeds),
            "same_milestones_as_the_evaluation": all(f["milestones"] == by_seed[f["seed"]]["milestones"]
                                                     for f in followed),
            "rested_on_base": sum(f["steps_resting_on_base"] > 0 for f in followed),
            "goal_wider_than_block_while_over_base": sum(f["goal_wider_than_block_while_over_base"] for f in followed),
            "released_while_over_base": sum(any(r["was_over"] for r in f["releases"]) for f in followed),
            "trials": followed}


if __name__ == "__main__":
    record, runs, cells = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3].split(",")
    trials = int(sys.argv[4]) if len(sys.argv) > 4 else 20
    print(json.dumps({cell: probe(record, runs, cell, trials) for cell in cells}, indent=2))
