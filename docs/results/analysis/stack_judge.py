"""Why does a stacking trial that ends with the block on the base not count? Each condition of the judge.

For each seed one `vital eval` trial (the same protocol: goal noise, pad, step limit); every n-th step
from --from on prints the top block's centre in the lower block's frame (mm), its lean from standing
(deg; from its z axis alone and from the nearest face normal), whether a finger pad touches it, and
its speed: the conditions `StackTask.judge` combines (on the top face, over the footprint, standing,
released, still).

    .venv/bin/python docs/results/analysis/stack_judge.py CKPT --task cube_stack --seeds 1002,1007 [--from 180] [--every 20]
"""

import argparse

import numpy as np

from sim_bridge.tasks.base import tilt, upright_tilt
from vital.eval.evaluate import run_trial


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", help="a `vital train` checkpoint")
    parser.add_argument("--task", default="cube_stack", choices=("cube_stack", "rect_stack"))
    parser.add_argument("--seeds", required=True, help="comma-separated trial seeds")
    parser.add_argument("--noise", type=float, default=0.0025)
    parser.add_argument("--from", dest="start", type=int, default=180, help="first step printed")
    parser.add_argument("--every", type=int, default=20)
    args = parser.parse_args()

    def on_step(lab, goal, info) -> None:
        step = info["step"]
        if step < args.start or step % args.every:
            return
        task, data = lab.task, lab.data
        top, bottom = data.xpos[task.top], data.xpos[task.bottom]
        local = data.xmat[task.bottom].reshape(3, 3).T @ (top - bottom)
        print(f"  {step:3d} top in base frame {np.round(local * 1000, 1)} mm, lean z {np.rad2deg(tilt(data.xmat[task.top])):5.1f}"
              f" / nearest allowed axis {np.rad2deg(upright_tilt(data.xmat[task.top], task.upright_axes)):5.1f} deg,"
              f" touched {task.touched_by_fingers(data, task.top)}, speed {np.linalg.norm(data.qvel[task.qvel['top']][:3]):.3f} m/s")

    for seed in (int(s) for s in args.seeds.split(",")):
        print(f"seed {seed}:")
        trial = run_trial(args.policy, args.task, seed, noise=args.noise, on_step=on_step)
        print(f"  success {trial.success} ({trial.reason}, {trial.steps} steps), milestones {trial.milestones}")


if __name__ == "__main__":
    main()
