"""The installed `vital` command: vital's commands (`vital.cli`) and those that run the ROS graph,
`vital bringup`, `vital bench graph` and `vital bench vr` (`vital_nodes.bringup`, `.bench_graph`, `.bench_vr`)."""

from __future__ import annotations

import argparse
import importlib.util

from vital.cli import main as vital_main
from vital.cli.common import print_json, task_name


def _cmd_bringup(args: argparse.Namespace) -> int:
    from .bringup import BringupConfig, bringup

    return bringup(BringupConfig(task=args.task, operator=args.operator, record=args.record, out=args.out,
                                 seed=args.seed, pad=args.pad, height=args.height, width=args.width,
                                 camera_processes=args.camera_processes, episodes=args.episodes,
                                 real_time=not args.lockstep, use_sim_time=args.lockstep))


def _cmd_bench_graph(args: argparse.Namespace) -> int:
    from .bench_graph import bench_graph

    print_json(bench_graph(args.task, seconds=args.seconds, collect_episodes=args.collect_episodes,
                            height=args.height, width=args.width))
    return 0


def _cmd_bench_vr(args: argparse.Namespace) -> int:
    from .bench_vr import bench_vr

    print_json(bench_vr(rates_hz=args.rate_hz, events=args.events, frame_hz=args.frame_hz, seconds=args.seconds))
    return 0


def _cmd_bench_shutdown(args: argparse.Namespace) -> int:
    from .bench_shutdown import bench_graph_shutdown, bench_shutdown

    if args.graph:
        report = bench_graph_shutdown(cycles=args.cycles, hang_s=args.hang_s, seed=args.seed)
        print_json(report)
        return 0 if report["graph"]["clean_cycles"] == args.cycles else 1
    report = bench_shutdown(cycles=args.cycles, nodes=args.nodes, hang_s=args.hang_s, seed=args.seed)
    print_json(report)
    return 1 if any(r["outcomes"].get("clean", 0) != r["cycles"] for r in report.values()) else 0


def _cmd_bench_soak(args: argparse.Namespace) -> int:
    from .bench_soak import bench_soak

    report = bench_soak(minutes=args.minutes, task=args.task, height=args.height, width=args.width, out=args.out)
    print_json(report)
    return 1 if report["damaged"] or report["lost"] or report["overflowed"] or report["killed_at_stop"] else 0


def _cmd_bench_fuzz_nodes(args: argparse.Namespace) -> int:
    if importlib.util.find_spec("hypothesis") is None:  # the test extra's: one line rather than a traceback
        raise SystemExit("vital bench fuzz-nodes: needs hypothesis (the test extra: pip install -e '.[test]')")
    from .bench_fuzz_nodes import CAMERAS, bench_fuzz_nodes

    cameras = CAMERAS
    if args.policy:  # render what the policy reads
        from vital.training.train import checkpoint_config

        cameras = checkpoint_config(args.policy)[1].cameras
    report = bench_fuzz_nodes(messages=args.messages, seed=args.seed, policy=args.policy, cameras=cameras,
                              height=args.height, width=args.width, out=args.out, only=args.topics)
    print_json(report)
    stopped = [n for n, running in report["running_after"].items() if not running]
    silent = [n for n, s in report["output_again_within_s"].items() if s is None]
    return 1 if stopped or silent or report["findings"] or any(c != 0 for c in report["exit_codes"].values()) else 0


def add_commands(sub, bench_sub) -> None:
    """bringup and bench graph: the commands that run the ROS graph."""
    up = sub.add_parser("bringup", help="start the ROS 2 node graph as processes; Ctrl-C stops it")
    up.add_argument("--task", type=task_name, required=True)
    up.add_argument("--operator", choices=("scripted", "keyboard", "vr", "none"), default="scripted")
    up.add_argument("--record", action="store_true", help="also start the recorder (bags under --out)")
    up.add_argument("--out", default="bags")
    up.add_argument("--seed", type=int, default=0)
    up.add_argument("--pad", choices=("train", "test"), default="train")
    up.add_argument("--height", type=int, default=240)
    up.add_argument("--width", type=int, default=320)
    up.add_argument("--camera-processes", type=int, default=2)
    up.add_argument("--episodes", type=int, default=0, help="with --record: stop after this many (0: never)")
    up.add_argument("--lockstep", action="store_true",
                    help="the sim steps in lockstep with its commander and publishes /clock, which every "
                         "other node runs on (faster than real time with the scripted operator)")
    up.set_defaults(func=_cmd_bringup)
    graph = bench_sub.add_parser("graph", help="the real-time ROS graph's rates and latencies, bag size, collect "
                                               "throughput (one JSON object)")
    graph.add_argument("--task", type=task_name, default="usb_plug")
    graph.add_argument("--seconds", type=float, default=30.0, help="recording time measured (default: 30)")
    graph.add_argument("--collect-episodes", type=int, default=3, help="vital collect episodes timed (default: 3)")
    graph.add_argument("--height", type=int, default=240)
    graph.add_argument("--width", type=int, default=320)
    graph.set_defaults(func=_cmd_bench_graph)
    vr = bench_sub.add_parser("vr", help="VR teleop over loopback: controller move -> goal topic latency, and the "
                                         "message rate the server answers and accepts (one JSON object)")
    vr.add_argument("--rate-hz", type=float, nargs="+", default=[10.0, 60.0],
                    help="teleop_node rate_hz values measured (default: 10, its default, and 60)")
    vr.add_argument("--events", type=int, default=100, help="controller moves timed per rate (default: 100)")
    vr.add_argument("--frame-hz", type=float, default=72.0, help="controller frames a second (default: 72, a Quest's)")
    vr.add_argument("--seconds", type=float, default=10.0,
                    help="how long frames are sent back to back for the server's rate (default: 10)")
    vr.set_defaults(func=_cmd_bench_vr)
    soak = bench_sub.add_parser("soak", help="the recording graph in real time for many minutes: per-topic minimum "
                                             "rates, node memory and file descriptors, lost messages, bag validity")
    soak.add_argument("--minutes", type=float, default=30.0, help="soak time after the first episode (default: 30)")
    soak.add_argument("--task", type=task_name, default="usb_plug")
    soak.add_argument("--height", type=int, default=240)
    soak.add_argument("--width", type=int, default=320)
    soak.add_argument("--out", default=None, help="where the bags go (default: a temporary folder)")
    soak.set_defaults(func=_cmd_bench_soak)
    from .bench_shutdown import NODES

    down = bench_sub.add_parser("shutdown", help="start and SIGINT each node again and again beside a running lab: "
                                                 "exit times, hangs (with their stacks), bad exits (one JSON object)")
    down.add_argument("--cycles", type=int, default=50, help="start-stop cycles per node (default: 50)")
    down.add_argument("--nodes", nargs="+", choices=tuple(NODES), default=list(NODES))
    down.add_argument("--hang-s", type=float, default=5.0, help="a node still running this long after SIGINT hangs")
    down.add_argument("--seed", type=int, default=0, help="seed of the random run time before each signal")
    down.add_argument("--graph", action="store_true", help="stop the whole bringup graph at once each cycle "
                                                          "(one SIGINT to every node; --nodes is not used)")
    down.set_defaults(func=_cmd_bench_shutdown)
    fuzz = bench_sub.add_parser("fuzz-nodes", help="random, malformed and extreme messages (hypothesis) on every "
                                                   "topic the lab's nodes subscribe to: do they all live, and say so")
    fuzz.add_argument("--messages", type=int, default=200, help="messages per topic (default: 200)")
    fuzz.add_argument("--seed", type=int, default=0)
    fuzz.add_argument("--topics", nargs="+", default=None, help="fuzz only these topics (default: every one "
                                                                 "a node of the lab subscribes to)")
    fuzz.add_argument("--policy", default=None, help="a `vital train` checkpoint: also fuzz policy_node")
    fuzz.add_argument("--height", type=int, default=48)
    fuzz.add_argument("--width", type=int, default=64)
    fuzz.add_argument("--out", default=None, help="where the node logs and bags go (default: a temporary folder)")
    fuzz.set_defaults(func=_cmd_bench_fuzz_nodes)


def main(argv: list[str] | None = None) -> int:
    return vital_main(argv, extra=(add_commands,))


if __name__ == "__main__":
    raise SystemExit(main())
