"""Where does a policy aim its grasp, against where the object is?

For each seed one `vital eval` trial (the same protocol unless told: 2.5 mm goal noise, test pad,
300 steps); the aim is the EE's x, y when it first comes down to ``--height`` above the table, and
its error is that minus the object's starting x, y. A policy that reads the object from its inputs
aims within a few mm; one that replays an average approach aims at the same place whatever the
seed (docs/results/recipe.md, the cube_stack camera cells).

    .venv/bin/python docs/results/analysis/grasp_aim.py CKPT --task cube_stack --seeds 1000-1007 \
        [--object top] [--pad test] [--noise 0.0025] [--set ensemble_k=0.01] [--json OUT]
"""

import argparse
import json

import numpy as np

from vital.eval.evaluate import run_trial
from vital.io.topics import OBJECT_NAMES


def seed_list(text: str) -> list[int]:
    """"1000-1007" or "0,2,5" -> seeds."""
    if "-" in text:
        first, last = (int(x) for x in text.split("-"))
        return list(range(first, last + 1))
    return [int(x) for x in text.split(",")]


def aim(policy: str, task: str, seed: int, target: str, height: float, pad: str, noise: float,
        overrides: tuple[str, ...]) -> dict:
    path = []

    def on_step(lab, goal, info) -> None:
        state = lab.privileged_state()
        path.append((state["ee_pos"].copy(), np.asarray(state["objects"][target])[:3].copy()))

    trial = run_trial(policy, task, seed, noise=noise, pad=pad, on_step=on_step, overrides=overrides)
    start = path[0][1]
    low = next((ee for ee, _ in path if ee[2] < height), None)
    return {"seed": seed, "success": trial.success, "milestones": trial.milestones,
            "object_xy_mm": (start[:2] * 1000).round(1).tolist(),
            "aim_xy_mm": None if low is None else (low[:2] * 1000).round(1).tolist(),
            "aim_error_xy_mm": None if low is None else ((low[:2] - start[:2]) * 1000).round(1).tolist()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", help="a `vital train` checkpoint")
    parser.add_argument("--task", required=True, choices=sorted(OBJECT_NAMES))
    parser.add_argument("--seeds", type=seed_list, default=seed_list("1000-1007"))
    parser.add_argument("--object", help="the object aimed at (default: the task's first)")
    parser.add_argument("--height", type=float, default=0.035, help="EE height (m) that counts as coming down")
    parser.add_argument("--pad", default="test")
    parser.add_argument("--noise", type=float, default=0.0025)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="deployment override")
    parser.add_argument("--json", help="write the per-seed rows and the summary here")
    args = parser.parse_args()
    target = args.object or OBJECT_NAMES[args.task][0]
    rows = []
    for seed in args.seeds:
        row = aim(args.policy, args.task, seed, target, args.height, args.pad, args.noise, tuple(args.set))
        rows.append(row)
        print(json.dumps(row), flush=True)
    errors = np.array([r["aim_error_xy_mm"] for r in rows if r["aim_error_xy_mm"] is not None])
    aims = np.array([r["aim_xy_mm"] for r in rows if r["aim_xy_mm"] is not None])
    objects = np.array([r["object_xy_mm"] for r in rows])
    summary = {"policy": args.policy, "task": args.task, "object": target, "pad": args.pad, "noise": args.noise,
               "overrides": args.set, "trials": len(rows), "came_down": len(errors),
               "aim_error_rms_mm": np.sqrt((errors ** 2).mean(0)).round(1).tolist() if len(errors) else None,
               "aim_spread_mm": aims.std(0).round(1).tolist() if len(aims) else None,
               "object_spread_mm": objects.std(0).round(1).tolist()}
    print(json.dumps(summary))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"summary": summary, "per_seed": rows}, f, indent=1)


if __name__ == "__main__":
    main()
