"""`vital demo`, `vital figure` and the lab's benchmarks (`vital bench sim|operators|gelsight|workspace`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import point, print_json, task_name, task_names


def _cmd_demo(args: argparse.Namespace) -> int:
    from ..eval.demo import end_to_end, run_demo

    run_demo(Path(args.out), tasks=args.task, seed=args.seed)
    if not args.scripted_only:
        end_to_end(Path(args.out), recipe=args.recipe, episodes=args.episodes, trials=args.trials)
    return 0


def _cmd_figure_gelsight(args: argparse.Namespace) -> int:
    from ..eval.figures import gelsight_figure

    print(gelsight_figure(Path(args.out), seed=args.seed))
    return 0


def _cmd_bench_sim(args: argparse.Namespace) -> int:
    from ..bench.lab import bench_sim

    result = bench_sim(args.task, height=args.height, width=args.width, seed=args.seed)
    if args.json:
        print_json(result)
    else:
        print(f"{args.task}: physics {result['physics_rtf']:.1f}x real time, with six cameras "
              f"{result['sensors_rtf']:.1f}x; {result['ms_per_camera_frame']:.2f} ms per camera frame; per 1 kHz tick "
              f"controller {result['us_per_tick_controller']:.0f} us, physics {result['us_per_tick_physics']:.0f} us")
    return 0


def _cmd_bench_operators(args: argparse.Namespace) -> int:
    from ..bench.lab import bench_operators

    tasks = args.task or (["usb_plug"] if args.blind else task_names())
    result = bench_operators(tasks, args.episodes, first_seed=args.first_seed, goal_noise=args.noise,
                             blind=args.blind)
    if args.json:
        print_json(result)
    else:
        for task, r in result.items():
            print(f"{task}: success {r['success_rate']:.2f} over {r['episodes']} episodes, "
                  f"mean length {r['mean_length']:.0f} steps")
    return 0


def _cmd_bench_gelsight(args: argparse.Namespace) -> int:
    from ..bench.lab import bench_gelsight

    result = bench_gelsight(args.task, pad=args.pad, one_core=not args.all_cores)
    if args.json:
        print_json(result)
    else:
        print(f"GelSight: {result['ms_per_frame']:.2f} ms per frame (p95 {result['p95_ms']:.2f}) "
              f"over {result['frames']} frames of {args.task}")
    return 0


def _cmd_bench_workspace(args: argparse.Namespace) -> int:
    from ..bench.lab import bench_workspace

    result = bench_workspace(args.low, args.high, task=args.task, bags=args.bags)
    if args.json:
        print_json(result)
    else:
        print(f"workspace {result['low']} .. {result['high']}: worst hold error {result['worst_error_mm']:.2f} mm")
        for corner in result["corners"]:
            print(f"  {corner['corner']}: max error {corner['max_error_mm']:.2f} mm, "
                  f"peak to peak {corner['peak_to_peak_mm']:.2f} mm")
        if "demo_goals" in result:
            goals = result["demo_goals"]
            print(f"demo goals ({goals['episodes']} episodes): {goals['low']} .. {goals['high']}")
    return 0


def add_commands(sub, bench_sub) -> None:
    """demo, figure, and the lab's benchmarks (bench sim, operators, gelsight, workspace)."""
    demo = sub.add_parser("demo", help="scripted operator through each task (contact sheets, videos), then the "
                          "pipeline end to end on a few demos: pretrain, train, evaluate, print the table")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.add_argument("--task", type=task_name, action="append", help="task (repeatable; default: all)")
    demo.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    demo.add_argument("--scripted-only", action="store_true", help="only the scripted episodes, no learning")
    demo.add_argument("--recipe", choices=("state", "vital"), default="state",
                      help="end-to-end run: state (privileged sim state, cube_stack, about 10 min) or vital "
                           "(pretraining, visuo-tactile ACT, usb_plug, about 21 min); printed when it starts")
    demo.add_argument("--episodes", type=int, default=None, help="demos collected for the end-to-end run "
                      "(default: the recipe's, 40)")
    demo.add_argument("--trials", type=int, default=None, help="evaluation trials of the end-to-end run "
                      "(default: the recipe's, 10)")
    demo.set_defaults(func=_cmd_demo, trains=True)

    figure = sub.add_parser("figure", help="figures from the simulated lab")
    figure_sub = figure.add_subparsers(dest="figure", required=True)
    gel_figure = figure_sub.add_parser("gelsight", help="LAB previews of typical contacts and of both gel pads")
    gel_figure.add_argument("--out", default="docs/gelsight.png")
    gel_figure.add_argument("--seed", type=int, default=3)
    gel_figure.set_defaults(func=_cmd_figure_gelsight)

    sim = bench_sub.add_parser("sim", help="real-time factor of physics alone and with six cameras")
    sim.add_argument("--task", type=task_name, default="usb_plug")
    sim.add_argument("--height", type=int, default=240)
    sim.add_argument("--width", type=int, default=320)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.set_defaults(func=_cmd_bench_sim)
    ops = bench_sub.add_parser("operators", help="scripted operators' success rate and episode length")
    ops.add_argument("--task", type=task_name, action="append", help="task (repeatable; default: all)")
    ops.add_argument("--episodes", type=int, default=50)
    ops.add_argument("--first-seed", type=int, default=0)
    ops.add_argument("--noise", type=float, default=0.0, help="std (m) of Gaussian goal noise (paper: 0.0025)")
    ops.add_argument("--blind", action="store_true", help="usb_plug operator without feedback after the grasp")
    ops.add_argument("--json", action="store_true", help="print one JSON object")
    ops.set_defaults(func=_cmd_bench_operators)
    gel = bench_sub.add_parser("gelsight", help="milliseconds per simulated GelSight frame")
    gel.add_argument("--task", type=task_name, default="usb_plug")
    gel.add_argument("--pad", choices=["train", "test"], default="train")
    gel.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    gel.add_argument("--json", action="store_true", help="print one JSON object")
    gel.set_defaults(func=_cmd_bench_gelsight)
    box = bench_sub.add_parser("workspace", help="how steadily the arm holds a goal at each corner of the "
                               "workspace box; with --bags, the box the demos' goals span")
    box.add_argument("--low", type=point, help="x,y,z (m) of the box's low corner (default: the lab's)")
    box.add_argument("--high", type=point, help="x,y,z (m) of the box's high corner (default: the lab's)")
    box.add_argument("--task", type=task_name, default="cube_stack", help="scene and home pose to start from")
    box.add_argument("--bags", help="episode bags whose goals to span (e.g. bags/cube_stack)")
    box.add_argument("--json", action="store_true", help="print one JSON object")
    box.set_defaults(func=_cmd_bench_workspace)
