"""The `vital` command line. Subcommands grow with the project; each one's --help documents it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _print_json(obj: dict) -> None:
    print(json.dumps(obj, indent=2))


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(Path(args.out), tasks=args.task, seed=args.seed)
    return 0


def _cmd_bench_sim(args: argparse.Namespace) -> int:
    from .bench import bench_sim

    result = bench_sim(args.task, height=args.height, width=args.width, seed=args.seed)
    if args.json:
        _print_json(result)
    else:
        print(f"{args.task}: physics {result['physics_rtf']:.1f}x real time, with six cameras "
              f"{result['sensors_rtf']:.1f}x; {result['ms_per_camera_frame']:.2f} ms per camera frame")
    return 0


def _cmd_bench_operators(args: argparse.Namespace) -> int:
    from .bench import bench_operators

    result = bench_operators(args.task or _task_names(), args.episodes, first_seed=args.first_seed)
    if args.json:
        _print_json(result)
    else:
        for task, r in result.items():
            print(f"{task}: success {r['success_rate']:.2f} over {r['episodes']} episodes, "
                  f"mean length {r['mean_length']:.0f} steps")
    return 0


def _task_names() -> list[str]:
    from sim_bridge.tasks import TASKS

    return list(TASKS)


def _task(name: str) -> str:
    """argparse type: a task name, or an error listing the valid ones."""
    from sim_bridge.tasks import TASKS

    if name not in TASKS:
        raise argparse.ArgumentTypeError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return name


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vital", description="VITaL Lab: visuo-tactile imitation learning.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="scripted operator through each task: contact sheets and videos")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.add_argument("--task", type=_task, action="append", help="task (repeatable; default: all)")
    demo.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="benchmarks that print figures")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    sim = bench_sub.add_parser("sim", help="real-time factor of physics alone and with six cameras")
    sim.add_argument("--task", type=_task, default="usb_plug")
    sim.add_argument("--height", type=int, default=240)
    sim.add_argument("--width", type=int, default=320)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.set_defaults(func=_cmd_bench_sim)
    ops = bench_sub.add_parser("operators", help="scripted operators' success rate and episode length")
    ops.add_argument("--task", type=_task, action="append", help="task (repeatable; default: all)")
    ops.add_argument("--episodes", type=int, default=50)
    ops.add_argument("--first-seed", type=int, default=0)
    ops.add_argument("--json", action="store_true", help="print one JSON object")
    ops.set_defaults(func=_cmd_bench_operators)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as error:
        print(f"vital: error: {error}", file=sys.stderr)
        return 2
