"""What does a policy do, step by step, in a seeded trial?

The traces behind docs/results/recipe.md's failure descriptions (the cube_stack placement that stops
15 mm above the resting height, opening the trigger part way): for each seed one `vital eval` trial
(the same protocol: goal noise, pad, step limit) with every n-th step printed: the EE position and
gripper width, the goal the policy sent (after the noise), and each object's position, all in mm,
with the task's milestones reached so far.

    .venv/bin/python docs/results/analysis/rollout_trace.py CKPT --task cube_stack --seeds 7000,7001 \
        [--every 10] [--noise 0.0025] [--set ensemble_k=0.01]
"""

import argparse

import numpy as np

from vital.eval.evaluate import run_trial


def mm(xyz) -> str:
    return str(np.round(np.asarray(xyz)[:3] * 1000).astype(int))


def trace(policy: str, task: str, seed: int, noise: float, overrides: tuple[str, ...]) -> tuple[object, list[str]]:
    rows = []

    def on_step(lab, goal, info) -> None:
        state = lab.privileged_state()
        reached = sorted(k for k, v in lab.milestones().items() if v)
        objects = " ".join(f"{name} {mm(pose)}" for name, pose in state["objects"].items())
        rows.append(f"{info['step']:3d} ee {mm(state['ee_pos'])} w {state['gripper_width'] * 1000:5.1f} "
                    f"goal {mm(goal)} gw {goal[3] * 1000:5.1f} {objects} {reached}")

    trial = run_trial(policy, task, seed, noise=noise, on_step=on_step, overrides=overrides)
    return trial, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", help="a `vital train` checkpoint")
    parser.add_argument("--task", required=True)
    parser.add_argument("--seeds", required=True, help="comma-separated trial seeds")
    parser.add_argument("--every", type=int, default=10, help="print every n-th step (and the last three)")
    parser.add_argument("--noise", type=float, default=0.0025)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a deployment setting")
    args = parser.parse_args()
    for seed in (int(s) for s in args.seeds.split(",")):
        trial, rows = trace(args.policy, args.task, seed, args.noise, tuple(args.set))
        print(f"seed {seed}: success {trial.success} ({trial.reason}, {trial.steps} steps), milestones {trial.milestones}")
        for row in rows[:: args.every] + rows[-3:]:
            print("   ", row)


if __name__ == "__main__":
    main()
